"""OpenEXR images: float32 channels, header metadata, and a spectral layout.

Files are single-part scanline images with 32-bit float channels and a lossless codec, so that
what is written is read back bitwise. Writes go through :func:`atomic_path`: a failed write
never leaves a partial file behind.

Spectral layout
---------------
:func:`write_spectral_exr` names the channel for wavelength ``λ`` nm ``S0.<λ>nm`` with a comma as
the decimal separator, ``S0.0550,000nm`` for 550 nm, as in the spectral OpenEXR layout of Fichet,
Pacanowski and Wilkie (JCGT 10(3), 2021) for emissive (Stokes ``S0``) spectra. The dot is EXR's
layer separator (layer ``S0``), which is why the number may not contain one. The integer part is
zero-padded to a common width (at least 4 digits) and three decimals are kept, so that the
names are unique and sort alphabetically (the order EXR stores channels in) in wavelength order.
Wavelengths closer than 0.001 nm would share a name and are refused. The exact float64
wavelengths are stored as well, as JSON in the string attribute ``wavelengths_nm``; readers
prefer it and fall back to the names for files from elsewhere. An optional RGB preview goes in
the plain channels ``R``, ``G``, ``B``; the units go in the string attribute ``units``.

Metadata
--------
Extra header attributes are ``str`` (EXR ``string``), ``int`` (EXR ``int``, 32-bit) and
``float`` (EXR ``double``, so no precision is lost). Two keys have a fixed meaning:
``wavelengths_nm`` (a sequence of positive wavelengths, stored as JSON) and ``units`` (a
``str``). The structural attributes of EXR (``channels``, ``compression``, ``dataWindow``, ...)
are not metadata: they are set from the arguments and not returned by the readers.
"""

from __future__ import annotations

import json
import numbers
import os
import re
from collections.abc import Mapping, Sequence

import numpy as np
import OpenEXR

from ._atomic import atomic_path

__all__ = [
    "DEFAULT_UNITS",
    "read_exr",
    "read_spectral_exr",
    "spectral_channel_names",
    "write_exr",
    "write_spectral_exr",
]

DEFAULT_UNITS = "W m^-2 sr^-1 nm^-1"
"""Spectral radiance, the default ``units`` of :func:`write_spectral_exr`."""

# Lossless codecs only: pmastro's images are data, and the round trip is bitwise.
_COMPRESSION = {
    "none": OpenEXR.NO_COMPRESSION,
    "rle": OpenEXR.RLE_COMPRESSION,
    "zips": OpenEXR.ZIPS_COMPRESSION,
    "zip": OpenEXR.ZIP_COMPRESSION,
    "piz": OpenEXR.PIZ_COMPRESSION,
}

# Set from the arguments or by the library; never user metadata, never returned as metadata.
_STRUCTURAL = frozenset(
    {
        "channels",
        "compression",
        "dataWindow",
        "displayWindow",
        "lineOrder",
        "pixelAspectRatio",
        "screenWindowCenter",
        "screenWindowWidth",
        "tiles",
        "type",
        "name",
        "version",
        "chunkCount",
    }
)
_WAVELENGTHS_KEY = "wavelengths_nm"
_UNITS_KEY = "units"
_RGB = ("R", "G", "B")
_EXR_MAGIC = b"\x76\x2f\x31\x01"
_INT32 = (-(2**31), 2**31 - 1)
_MAX_NAME_BYTES = 255  # EXR's limit on attribute and channel names (long-name files)
_SPECTRAL_RE = re.compile(r"^S0\.(\d+(?:,\d*)?|,\d+)nm$")


# ----------------------------------------------------------------------------- validation


def _check_name(what: str, name) -> str:
    if not isinstance(name, str):
        raise TypeError(f"{what} {name!r} must be a str, got {type(name).__name__}.")
    if not name or "\x00" in name or len(name.encode("utf-8")) > _MAX_NAME_BYTES:
        raise ValueError(
            f"{what} {name!r} is not allowed: it must be a non-empty str of at most "
            f"{_MAX_NAME_BYTES} UTF-8 bytes without NUL characters."
        )
    return name


def _as_channel(name: str, value) -> np.ndarray:
    label = f"channels[{name!r}]"
    try:
        a = np.asarray(value)
    except Exception as e:  # pragma: no cover - exotic inputs
        raise TypeError(f"{label} must be a numeric array, got {type(value).__name__}.") from e
    if not (np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)):
        raise TypeError(f"{label} must hold real numbers, got dtype {a.dtype}.")
    if a.ndim != 2:
        raise ValueError(f"{label} must be 2-D (H, W), got shape {a.shape}.")
    if a.size == 0:
        raise ValueError(f"{label} is empty (shape {a.shape}); H and W must be >= 1.")
    nan = np.isnan(a) if a.dtype.kind == "f" else None
    if nan is not None and nan.any():
        y, x = (int(i) for i in np.argwhere(nan)[0])
        raise ValueError(
            f"{label} contains NaN (first at pixel y={y}, x={x}); inf is allowed, NaN is not."
        )
    with np.errstate(over="ignore"):
        f32 = np.ascontiguousarray(a, dtype=np.float32)
    overflow = np.isinf(f32) & ~np.isinf(a)
    if overflow.any():
        y, x = (int(i) for i in np.argwhere(overflow)[0])
        raise ValueError(
            f"{label}={a[y, x].item()!r} at pixel y={y}, x={x} is beyond the float32 range "
            f"(|x| <= {np.finfo(np.float32).max:.6g}) and would become inf."
        )
    return f32


def _gather_channels(channels, channel_names) -> dict[str, np.ndarray]:
    if isinstance(channels, Mapping):
        if channel_names is not None:
            raise ValueError(
                "channel_names is only for an (H, W, C) array; a dict of channels is named by "
                "its keys."
            )
        items = list(channels.items())
    else:
        a = np.asarray(channels)
        if a.ndim != 3:
            raise ValueError(
                "channels must be a dict name -> (H, W) array or an (H, W, C) array with "
                f"channel_names, got an array of shape {a.shape}."
            )
        if channel_names is None:
            raise ValueError(
                f"channels is an (H, W, C) array of shape {a.shape}: channel_names (C names) "
                "is required."
            )
        if isinstance(channel_names, str) or not isinstance(channel_names, Sequence):
            raise TypeError(
                f"channel_names must be a list of str, got {type(channel_names).__name__}."
            )
        if len(channel_names) != a.shape[2]:
            raise ValueError(
                f"len(channel_names)={len(channel_names)} does not match the number of channels "
                f"channels.shape[2]={a.shape[2]} (shape {a.shape})."
            )
        if len(set(channel_names)) != len(channel_names):
            dup = sorted({n for n in channel_names if list(channel_names).count(n) > 1})
            raise ValueError(f"channel_names must be unique, got duplicates {dup}.")
        items = [(n, a[:, :, i]) for i, n in enumerate(channel_names)]
    if not items:
        raise ValueError("channels is empty: an EXR image needs at least one channel.")
    out: dict[str, np.ndarray] = {}
    first = None
    for name, value in items:
        _check_name("channel name", name)
        arr = _as_channel(name, value)
        if first is None:
            first = (name, arr.shape)
        elif arr.shape != first[1]:
            raise ValueError(
                f"channels[{name!r}] has shape {arr.shape} but channels[{first[0]!r}] has "
                f"shape {first[1]}; all channels must have the same (H, W)."
            )
        out[name] = arr
    return out


def _check_wavelengths(label: str, wavelengths_nm) -> np.ndarray:
    if isinstance(wavelengths_nm, (str, bytes)):
        raise TypeError(f"{label} must be a sequence of numbers, got {wavelengths_nm!r}.")
    try:
        w = np.asarray(wavelengths_nm, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise TypeError(f"{label} must be a sequence of numbers, got {wavelengths_nm!r}.") from e
    if w.ndim != 1:
        raise ValueError(f"{label} must be 1-D, got shape {w.shape}.")
    if w.size == 0:
        raise ValueError(f"{label} is empty; give at least one wavelength.")
    bad = ~np.isfinite(w) | (w <= 0)
    if bad.any():
        i = int(np.argmax(bad))
        raise ValueError(
            f"{label}[{i}]={float(w[i])!r} is not allowed: wavelengths must be finite and > 0."
        )
    return w


def _header_value(key: str, value):
    """Validate one metadata entry; return the object the OpenEXR binding stores losslessly."""
    if key == _WAVELENGTHS_KEY:
        w = _check_wavelengths(f"metadata[{key!r}]", value)
        return json.dumps([float(x) for x in w])  # repr of each float: exact round trip
    if key == _UNITS_KEY and not isinstance(value, str):
        raise TypeError(f"metadata[{key!r}] must be a str, got {type(value).__name__}.")
    if isinstance(value, np.generic) or (
        getattr(value, "shape", None) == () and hasattr(value, "dtype")
    ):
        value = np.asarray(value).item()  # NumPy / JAX scalars -> Python scalars
    if isinstance(value, str):
        return value
    if isinstance(value, bool):
        raise TypeError(
            f"metadata[{key!r}]={value!r} is a bool, which EXR cannot store as such; "
            "allowed: str, int, float (use 0/1 or 'true'/'false')."
        )
    if isinstance(value, numbers.Integral):
        v = int(value)
        if not _INT32[0] <= v <= _INT32[1]:
            raise ValueError(
                f"metadata[{key!r}]={v} does not fit an EXR int attribute (32-bit, "
                f"[{_INT32[0]}, {_INT32[1]}]); store it as a str."
            )
        return v
    if isinstance(value, numbers.Real):
        # A Python float would become a 32-bit EXR float; a 1-element float64 array becomes an
        # EXR double, which read_exr turns back into a float.
        return np.array([float(value)], dtype=np.float64)
    raise TypeError(f"metadata[{key!r}] has type {type(value).__name__}; allowed: str, int, float.")


def _build_header(metadata, compression: str) -> dict:
    if compression not in _COMPRESSION:
        raise ValueError(
            f"compression={compression!r} is not allowed: use one of {sorted(_COMPRESSION)} "
            "(lossless codecs only)."
        )
    header = {"compression": _COMPRESSION[compression], "type": OpenEXR.scanlineimage}
    if metadata is None:
        return header
    if not isinstance(metadata, Mapping):
        raise TypeError(f"metadata must be a dict, got {type(metadata).__name__}.")
    for key, value in metadata.items():
        _check_name("metadata key", key)
        if key in _STRUCTURAL:
            raise ValueError(
                f"metadata key {key!r} is reserved: EXR sets it from the image and the "
                "arguments (compression=...)."
            )
        header[key] = _header_value(key, value)
    return header


# ----------------------------------------------------------------------------- writing


def write_exr(
    path: str | os.PathLike[str],
    channels,
    *,
    channel_names: Sequence[str] | None = None,
    metadata: Mapping[str, object] | None = None,
    compression: str = "zip",
) -> None:
    """Write float32 channels and header metadata to an OpenEXR file, atomically.

    Args:
        path: the file to write (replaced if it exists, only once the new one is complete).
        channels: a dict name -> (H, W) array, or an (H, W, C) array with ``channel_names``.
            NumPy or JAX arrays of real numbers, all of one shape; stored as float32. ``inf``
            is allowed, NaN is not (``ValueError`` naming the channel), nor are finite values
            beyond the float32 range.
        channel_names: the C channel names when ``channels`` is an array.
        metadata: extra header attributes, ``str`` -> ``str | int | float``; see the module
            docstring for ``wavelengths_nm`` and ``units``.
        compression: ``"zip"`` (default), ``"zips"``, ``"piz"``, ``"rle"`` or ``"none"``.

    EXR stores channels in alphabetical order; :func:`read_exr` documents the order it returns.
    """
    chans = _gather_channels(channels, channel_names)
    header = _build_header(metadata, compression)
    # The binding replaces the dicts' values in place (arrays -> Channel); give it its own.
    with OpenEXR.File(dict(header), dict(chans)) as exr, atomic_path(path) as tmp:
        exr.write(tmp)


def spectral_channel_names(wavelengths_nm) -> list[str]:
    """EXR channel names for wavelengths in nm: ``[550.0, 1000.5] -> ['S0.0550,000nm',
    'S0.1000,500nm']``. See the module docstring for the layout."""
    w = _check_wavelengths("wavelengths_nm", wavelengths_nm)
    numbers = [f"{x:.3f}" for x in w.tolist()]
    # Pad after rounding: 9999.9996 formats as "10000.000" and sets the width itself.
    width = max(8, *(len(n) for n in numbers))
    names = ["S0." + n.zfill(width).replace(".", ",") + "nm" for n in numbers]
    if len(set(names)) != len(names):
        i = next(i for i, n in enumerate(names) if names.index(n) != i)
        j = names.index(names[i])
        raise ValueError(
            f"wavelengths_nm[{j}]={w.tolist()[j]!r} and wavelengths_nm[{i}]={w.tolist()[i]!r} "
            f"are closer than 0.001 nm and would share the channel name {names[i]!r}."
        )
    return names


def write_spectral_exr(
    path: str | os.PathLike[str],
    image,
    wavelengths_nm,
    *,
    rgb=None,
    units: str | None = None,
    metadata: Mapping[str, object] | None = None,
    compression: str = "zip",
) -> None:
    """Write a spectral image [H, W, n_wl] (plus an optional RGB [H, W, 3]) to EXR, atomically.

    Channels are named by wavelength as described in the module docstring (``S0.0550,000nm``);
    ``wavelengths_nm`` (length n_wl, strictly increasing, > 0) is also stored exactly in the
    header. ``units`` defaults to ``metadata["units"]`` if given, else ``DEFAULT_UNITS``
    (spectral radiance). ``metadata`` holds further attributes as in :func:`write_exr`; the
    metadata returned by :func:`read_spectral_exr` can be passed back unchanged.
    """
    img = np.asarray(image)
    if img.ndim != 3:
        raise ValueError(f"image must be 3-D (H, W, n_wl), got shape {img.shape}.")
    if img.size == 0:
        raise ValueError(f"image is empty (shape {img.shape}); H, W and n_wl must be >= 1.")
    w = _check_wavelengths("wavelengths_nm", wavelengths_nm)
    if w.shape[0] != img.shape[2]:
        raise ValueError(
            f"len(wavelengths_nm)={w.shape[0]} does not match the number of wavelengths of "
            f"image, image.shape[2]={img.shape[2]} (shape {img.shape})."
        )
    if np.any(np.diff(w) <= 0):
        i = int(np.argmax(np.diff(w) <= 0))
        raise ValueError(
            "wavelengths_nm must be strictly increasing, got "
            f"wavelengths_nm[{i}]={w.tolist()[i]!r} >= wavelengths_nm[{i + 1}]="
            f"{w.tolist()[i + 1]!r}; sort them together with image's last axis."
        )
    meta = dict(metadata) if metadata is not None else {}
    if _WAVELENGTHS_KEY in meta:
        raise ValueError(
            f"metadata[{_WAVELENGTHS_KEY!r}] is set from the wavelengths_nm argument; "
            "remove it from metadata."
        )
    if units is None:
        units = meta.get(_UNITS_KEY, DEFAULT_UNITS)
    elif _UNITS_KEY in meta and meta[_UNITS_KEY] != units:
        raise ValueError(
            f"units={units!r} contradicts metadata['units']={meta[_UNITS_KEY]!r}; give one."
        )
    if not isinstance(units, str):
        raise TypeError(f"units must be a str, got {type(units).__name__}.")
    meta[_WAVELENGTHS_KEY] = w
    meta[_UNITS_KEY] = units

    names = spectral_channel_names(w)
    chans = {n: img[:, :, k] for k, n in enumerate(names)}
    if rgb is not None:
        rgb = np.asarray(rgb)
        if rgb.shape != (*img.shape[:2], 3):
            raise ValueError(
                f"rgb must have shape (H, W, 3) = {(*img.shape[:2], 3)} to match image "
                f"{img.shape}, got shape {rgb.shape}."
            )
        chans.update({c: rgb[:, :, k] for k, c in enumerate(_RGB)})
    write_exr(path, chans, metadata=meta, compression=compression)


# ----------------------------------------------------------------------------- reading


def _parse_spectral(name: str) -> float | None:
    m = _SPECTRAL_RE.match(name)
    return float(m.group(1).replace(",", ".")) if m else None


def _metadata_value(key: str, value):
    if key == _WAVELENGTHS_KEY and isinstance(value, str):
        try:
            w = json.loads(value)
        except json.JSONDecodeError:
            return value
        if isinstance(w, list) and all(isinstance(x, (int, float)) for x in w):
            return [float(x) for x in w]
        return value
    if isinstance(value, np.ndarray) and value.shape == (1,) and value.dtype == np.float64:
        return float(value[0])  # an EXR double
    return value


def _order(names: list[str]) -> list[str]:
    spectral = sorted(
        (n for n in names if _parse_spectral(n) is not None), key=lambda n: _parse_spectral(n)
    )
    colour = [c for c in (*_RGB, "A") if c in names]
    rest = sorted(n for n in names if n not in spectral and n not in colour)
    return spectral + colour + rest


def read_exr(path: str | os.PathLike[str]) -> tuple[dict[str, np.ndarray], dict[str, object]]:
    """Read a single-part OpenEXR image: ``(channels, metadata)``.

    ``channels`` maps each name to an (H, W) float32 array (HALF channels are widened exactly;
    UINT channels are refused), in this order: spectral channels ``S0.<λ>nm`` by wavelength,
    then ``R``, ``G``, ``B``, ``A``, then the rest alphabetically. ``metadata`` holds the header
    attributes other than EXR's structural ones, with ``wavelengths_nm`` as a list of floats
    and EXR doubles as floats.

    Raises ``FileNotFoundError`` for a missing file and ``ValueError`` for a file that is not a
    readable single-part scanline or tiled OpenEXR image.
    """
    fname = os.fspath(path)
    with open(fname, "rb") as f:  # FileNotFoundError / IsADirectoryError name the path
        magic = f.read(4)
    if magic != _EXR_MAGIC:
        raise ValueError(
            f"{fname!r} is not an OpenEXR file (it does not start with the EXR magic number)."
        )
    try:
        with OpenEXR.File(fname, separate_channels=True) as exr:
            parts = len(exr.parts)
            header = dict(exr.header())
            raw = {n: c.pixels for n, c in exr.channels().items()}
    except Exception as e:
        raise ValueError(f"{fname!r} could not be read as OpenEXR: {e}") from e
    if parts != 1:
        raise ValueError(f"{fname!r} has {parts} parts; read_exr reads single-part images only.")
    if header.get("type") not in (OpenEXR.scanlineimage, OpenEXR.tiledimage):
        raise ValueError(
            f"{fname!r} is a {header.get('type')} image; read_exr reads flat (scanline or tiled) "
            "images only."
        )
    channels: dict[str, np.ndarray] = {}
    for name in _order(list(raw)):
        px = np.asarray(raw[name])
        if px.dtype not in (np.float32, np.float16):
            raise ValueError(
                f"{fname!r}: channel {name!r} has pixel type {px.dtype}; read_exr returns "
                "float32 and reads FLOAT and HALF channels only."
            )
        channels[name] = px.astype(np.float32, copy=False)
    metadata = {k: _metadata_value(k, v) for k, v in header.items() if k not in _STRUCTURAL}
    return channels, metadata


def read_spectral_exr(
    path: str | os.PathLike[str],
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, dict[str, object]]:
    """Read a spectral EXR: ``(image, wavelengths_nm, rgb, metadata)``.

    ``image`` is float32 [H, W, n_wl] in increasing wavelength order, ``wavelengths_nm`` the
    float64 wavelengths (exactly as written, from the ``wavelengths_nm`` attribute; parsed from
    the channel names if that is absent or does not match them), ``rgb`` float32 [H, W, 3] or
    ``None`` when the file has no R, G, B channels, and ``metadata`` the other header attributes
    (``units`` included, ``wavelengths_nm`` not).

    Raises ``ValueError`` for a file without spectral channels, with only some of R, G, B, or
    with other channels (read those with :func:`read_exr`).
    """
    channels, metadata = read_exr(path)
    fname = os.fspath(path)
    spectral = [n for n in channels if _parse_spectral(n) is not None]
    if not spectral:
        raise ValueError(
            f"{fname!r} has no spectral channels named 'S0.<wavelength>nm' "
            f"(channels: {list(channels)}); use read_exr."
        )
    present = [c for c in _RGB if c in channels]
    if present and len(present) != 3:
        raise ValueError(f"{fname!r} has channels {present} but not all of R, G, B.")
    extra = [n for n in channels if n not in spectral and n not in _RGB]
    if extra:
        raise ValueError(
            f"{fname!r} has channels {extra} besides the spectral ones and R, G, B; "
            "use read_exr to read them."
        )
    shapes = {channels[n].shape for n in channels}
    if len(shapes) != 1:
        raise ValueError(f"{fname!r}: channels have different shapes {sorted(shapes)}.")

    parsed = np.array([_parse_spectral(n) for n in spectral], dtype=np.float64)
    stored = metadata.pop(_WAVELENGTHS_KEY, None)
    wavelengths = parsed
    if isinstance(stored, list) and len(stored) == len(spectral):
        try:
            if spectral_channel_names(stored) == spectral:
                wavelengths = np.array(stored, dtype=np.float64)
        except (TypeError, ValueError):
            pass  # inconsistent attribute: the channel names are the truth
    image = np.stack([channels[n] for n in spectral], axis=-1)
    rgb = np.stack([channels[c] for c in _RGB], axis=-1) if present else None
    return image, wavelengths, rgb, metadata
