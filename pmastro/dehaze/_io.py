"""Readers and writers for dehazing: GeoTIFF (tifffile), PNG/JPEG, EXR, Landsat MTL (.txt and
.json), the openEO scenes' meta.json and a simple angles JSON. Eager NumPy, at the edge.

An input becomes a :class:`Scene`: TOA reflectance (bands, rows, cols) float64 with NaN for
nodata, a saturation mask, band names, the sensor name if known, the geometry if known, and the
GeoTIFF tags to copy onto the outputs.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import re
from pathlib import Path

import numpy as np

from ..io import atomic_path

GEO_TAGS = (33550, 33922, 34264, 34735, 34736, 34737)  # pixel scale, tiepoint, transform, keys

__all__ = ["Scene", "TiledScene", "GeoTiffWindows", "open_scene_tiled", "read_scene",
           "read_mtl", "read_geotiff", "write_geotiff", "write_outputs", "read_angles_json",
           "GEO_TAGS", "preview_rgb"]


@dataclasses.dataclass
class Scene:
    toa: np.ndarray                    # (nb, H, W) float64 TOA reflectance, NaN = nodata
    saturated: np.ndarray              # (H, W) bool: some band saturated
    band_names: list[str] | None
    sensor: str | None
    geometry: dict                     # sun_zenith, view_zenith, relative_azimuth (deg) if known
    geotags: list                      # tifffile extratags to copy
    source: str
    notes: list[str] = dataclasses.field(default_factory=list)


# ----------------------------------------------------------------------------- metadata

def _parse_mtl_txt(text: str) -> dict:
    out: dict = {}
    for line in text.splitlines():
        m = re.match(r"\s*([A-Z0-9_]+)\s*=\s*(.+?)\s*$", line)
        if not m or m.group(1) in ("GROUP", "END_GROUP"):
            continue
        k, v = m.group(1), m.group(2).strip('"')
        try:
            out[k] = float(v)
        except ValueError:
            out[k] = v
    return out


def _flatten(d, out):
    for k, v in d.items():
        if isinstance(v, dict):
            _flatten(v, out)
        else:
            out[k] = v
    return out


def read_mtl(path) -> dict:
    """Landsat MTL (.txt ODL or .json) -> {sun_elevation, sun_azimuth, earth_sun_distance,
    reflectance_mult: {band number: value}, reflectance_add: {...}}."""
    p = Path(path)
    text = p.read_text()
    flat = _flatten(json.loads(text), {}) if p.suffix.lower() == ".json" else _parse_mtl_txt(text)
    try:
        res = {"sun_elevation": float(flat["SUN_ELEVATION"]),
               "sun_azimuth": float(flat["SUN_AZIMUTH"]),
               "earth_sun_distance": float(flat.get("EARTH_SUN_DISTANCE", np.nan))}
    except KeyError as e:
        raise ValueError(f"MTL file {p} lacks {e.args[0]}.") from e
    for kind in ("MULT", "ADD"):
        res[f"reflectance_{kind.lower()}"] = {
            int(m.group(1)): float(v) for k, v in flat.items()
            if (m := re.fullmatch(rf"REFLECTANCE_{kind}_BAND_(\d+)", k))}
    return res


def read_angles_json(path) -> dict:
    """``{"sun_zenith": .., "view_zenith": .., "relative_azimuth": ..}`` (degrees); or
    sun_azimuth + view_azimuth instead of relative_azimuth."""
    d = json.loads(Path(path).read_text())
    g = {}
    if "sun_zenith" in d:
        g["sun_zenith"] = float(d["sun_zenith"])
    if "view_zenith" in d:
        g["view_zenith"] = float(d["view_zenith"])
    if "relative_azimuth" in d:
        g["relative_azimuth"] = float(d["relative_azimuth"])
    elif "sun_azimuth" in d and "view_azimuth" in d:
        g["relative_azimuth"] = abs(float(d["sun_azimuth"]) - float(d["view_azimuth"]))
    return g


def _openeo_meta(d: dict) -> tuple[dict, str | None]:
    geo = d.get("geometry_from_source_rasters", {})
    g = {}
    if "sun_zenith_deg" in geo:
        g["sun_zenith"] = float(geo["sun_zenith_deg"]["mean"])
    if "view_zenith_deg" in geo:
        g["view_zenith"] = float(geo["view_zenith_deg"]["mean"])
    if "icor_relative_azimuth_deg" in geo:
        g["relative_azimuth"] = float(geo["icor_relative_azimuth_deg"]["mean"])
    elif "sun_azimuth_deg" in geo and "view_azimuth_deg" in geo:
        g["relative_azimuth"] = abs(geo["sun_azimuth_deg"]["mean"]
                                    - geo["view_azimuth_deg"]["mean"])
    s = str(d.get("sensor", "")).lower()
    sensor = ("sentinel2_msi" if "sentinel-2" in s else "landsat8_oli" if "landsat-8" in s
              else None)
    return g, sensor


# ----------------------------------------------------------------------------- GeoTIFF

def read_geotiff(path):
    """-> (data (bands, H, W) in file dtype, extratags list, description str, nodata or None).

    A file tifffile cannot parse or decode (truncated, corrupted, not a TIFF) raises
    ``ValueError`` naming the path; a missing file raises ``FileNotFoundError``."""
    import tifffile

    if not Path(path).exists():
        raise FileNotFoundError(f"{path}: no such file")
    try:
        with tifffile.TiffFile(path) as tf:
            page = tf.pages[0]
            data = tf.series[0].asarray()
            tags = [(t.code, int(t.dtype), t.count, t.value, True) for t in page.tags.values()
                    if t.code in GEO_TAGS]
            desc = page.tags[270].value if 270 in page.tags else ""
            nod = page.tags[42113].value if 42113 in page.tags else None
            contig = page.planarconfig == 1 and page.samplesperpixel > 1
    except Exception as e:  # noqa: BLE001 - tifffile/imagecodecs raise many types on bad bytes
        raise ValueError(f"{path}: not a readable (Geo)TIFF: {type(e).__name__}: {e}") from None
    if not isinstance(data, np.ndarray) or data.dtype.kind not in "uif":
        raise ValueError(f"{path}: (Geo)TIFF pixels of type {getattr(data, 'dtype', '?')}; "
                         "allowed: integer or float samples.")
    if data.ndim == 2:
        data = data[None]
    elif data.ndim == 3 and contig:
        data = np.moveaxis(data, -1, 0)
    elif data.ndim != 3:
        raise ValueError(f"{path}: image of shape {data.shape}; allowed: (rows, cols) or "
                         f"(bands, rows, cols).")
    nodata = None
    if nod is not None:
        with contextlib.suppress(ValueError):
            nodata = float(str(nod).strip().strip("\x00"))
    return data, tags, str(desc), nodata


def write_geotiff(path, data, *, geotags=(), description="", nodata=None):
    """Write (bands, H, W) planar, zlib, with the given GeoTIFF extratags; atomic."""
    import tifffile

    data = np.asarray(data)
    tags = list(geotags)
    if nodata is not None:
        tags.append((42113, 2, 0, str(nodata), True))
    if data.ndim == 3 and data.shape[0] == 1:
        data = data[0]
    planar = "separate" if data.ndim == 3 else None
    with atomic_path(path) as tmp:
        tifffile.imwrite(tmp, data, photometric="minisblack", planarconfig=planar,
                         compression="zlib", description=description, extratags=tags,
                         metadata=None)


# ----------------------------------------------------------------------------- scenes

def _find(directory: Path, patterns):
    for pat in patterns:
        hits = sorted(directory.glob(pat))
        if hits:
            return hits[0]
    return None


def _desc_bands(desc: str):
    with contextlib.suppress(ValueError, TypeError, KeyError):
        return [str(b) for b in json.loads(desc)["bands"]]  # what write_outputs writes
    m = re.search(r"bands=([A-Za-z0-9_,]+)", desc)
    return m.group(1).split(",") if m else None


def _scene_metadata(p: Path, meta, sensor_default):
    """Metadata next to ``p`` (meta.json, *_MTL.txt / *_MTL.json, crop.json, angles.json) or in
    ``meta`` -> (geometry, sensor, band_names, notes, mtl)."""
    directory = p.parent
    geometry: dict = {}
    sensor = sensor_default
    band_names = None
    notes: list[str] = []
    metas = [Path(meta)] if meta else []
    if not meta:
        for pats in (["meta.json"], ["*_MTL.txt", "*_MTL.json"], ["crop.json"],
                     ["angles.json"]):
            f = _find(directory, pats)
            if f is not None:
                metas.append(f)
    mtl = None
    for m in metas:
        try:
            if m.name.upper().endswith(("_MTL.TXT", "_MTL.JSON")):
                mtl = read_mtl(m)
                sensor = sensor or "landsat8_oli"
                geometry.update(sun_zenith=90.0 - mtl["sun_elevation"], view_zenith=0.0,
                                relative_azimuth=0.0)
                notes.append(f"geometry and scaling from {m.name} (view assumed nadir)")
            else:
                d = json.loads(m.read_text())
                if "geometry_from_source_rasters" in d or "toa_bands" in d:
                    g, s = _openeo_meta(d)
                    geometry.update(g)
                    sensor = sensor or s
                    band_names = band_names or d.get("toa_bands")
                    notes.append(f"geometry from {m.name}")
                elif "bands" in d and isinstance(d["bands"], list):
                    band_names = [str(b) for b in d["bands"]]
                else:
                    geometry.update(read_angles_json(m))
                    notes.append(f"geometry from {m.name}")
        except (OSError, json.JSONDecodeError, KeyError, TypeError, ValueError) as e:
            raise ValueError(f"cannot read metadata file {str(m)!r}: {e}") from e

    return geometry, sensor, band_names, notes, mtl


def read_scene(path, *, meta=None, sensor_default=None) -> Scene:
    """Read an input image and the metadata next to it (meta.json, *_MTL.txt / *_MTL.json,
    crop.json, angles.json) or in ``meta``. Raises ValueError naming the problem."""
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"cannot read input {str(p)!r}: no such file.")
    ext = p.suffix.lower()
    geometry, sensor, band_names, notes, mtl = _scene_metadata(p, meta, sensor_default)
    geotags: list = []
    saturated = None
    if ext in (".tif", ".tiff"):
        try:
            raw, geotags, desc, nodata = read_geotiff(p)
        except Exception as e:  # tifffile's errors vary (TiffFileError, struct.error, ...)
            raise ValueError(f"cannot read input {str(p)!r} as a TIFF: {e}") from e
        band_names = band_names or _desc_bands(desc)
        toa, saturated = _raw_to_toa(raw, mtl=mtl, band_names=band_names, sensor=sensor,
                                     nodata=nodata)
    elif ext in (".png", ".jpg", ".jpeg"):
        from PIL import Image, UnidentifiedImageError
        try:
            with Image.open(p) as im:
                arr = np.asarray(im.convert("RGB"))
        except (UnidentifiedImageError, OSError) as e:
            raise ValueError(f"cannot read input {str(p)!r} as an image: {e}") from e
        toa = np.moveaxis(arr, -1, 0).astype(np.float64) / 255.0
        saturated = np.any(arr == 255, axis=-1)
        sensor = sensor or "rgb_camera"
        band_names = band_names or ["R", "G", "B"]
        notes.append("8-bit image without calibration: value/255 taken as TOA reflectance")
    elif ext == ".exr":
        from ..io import read_exr
        try:
            ch, md = read_exr(p)
        except (ValueError, OSError) as e:
            raise ValueError(f"cannot read input {str(p)!r} as EXR: {e}") from e
        names = [n for n in ch if n not in ("A", "nodata", "saturated")
                 and not n.endswith(".sigma")]
        toa = np.stack([ch[n] for n in names]).astype(np.float64)
        if "nodata" in ch:
            toa[:, ch["nodata"] > 0.5] = np.nan
        band_names = band_names or names
    else:
        raise ValueError(f"cannot read input {str(p)!r}: unknown format {ext!r}; allowed: "
                         f".tif/.tiff, .png, .jpg/.jpeg, .exr.")
    if saturated is None:
        saturated = np.zeros(toa.shape[1:], bool)
    return Scene(toa=toa, saturated=saturated, band_names=band_names, sensor=sensor,
                 geometry=geometry, geotags=geotags, source=str(p), notes=notes)


def _raw_to_toa(raw, *, mtl, band_names, sensor, nodata, bands=None, n_bands=None):
    """File values (nb', h, w) -> (TOA reflectance float64 with NaN = nodata, saturated (h, w)
    bool or None). ``bands``: the file's band indices of ``raw`` (default all); ``n_bands``: the
    file's band count. The same rule for a whole image and for a window of it."""
    if np.issubdtype(raw.dtype, np.integer):
        info = np.iinfo(raw.dtype)
        if mtl is not None:
            fill = raw == 0
            nodata_mask = fill
            sat = (raw == info.max) & ~fill
            toa = _mtl_reflectance(raw, mtl, band_names, bands=bands, n_bands=n_bands)
        else:
            from ._sensors import load_sensor
            scale, nd = 1e-4, nodata
            if sensor is not None:
                sen = load_sensor(sensor)
                scale = sen.reflectance_scale
                nd = nodata if nodata is not None else sen.nodata
            nodata_mask = (raw == nd) if nd is not None else np.zeros(raw.shape, bool)
            sat = (raw >= info.max - 1) & ~nodata_mask
            toa = raw.astype(np.float64) * scale
        toa[nodata_mask] = np.nan
        return toa, np.any(sat, axis=0)
    toa = raw.astype(np.float64)
    if nodata is not None and np.isfinite(nodata):
        toa[raw == nodata] = np.nan
    return toa, None


def _mtl_reflectance(raw, mtl, band_names, *, bands=None, n_bands=None):
    nb = raw.shape[0] if n_bands is None else n_bands
    if band_names is None:
        raise ValueError("the MTL scaling needs the file's band names (crop.json, the TIFF "
                         "description or --bands).")
    if len(band_names) != nb:
        raise ValueError(f"wrong band count: the file has {nb} bands but its metadata names "
                         f"{len(band_names)} ({','.join(band_names)}).")
    sin_e = np.sin(np.deg2rad(mtl["sun_elevation"]))
    out = np.empty(raw.shape, np.float64)
    idx = range(raw.shape[0]) if bands is None else bands
    for i, j in enumerate(idx):
        name = band_names[j]
        m = re.search(r"(\d+)", name)
        k = int(m.group(1)) if m else -1
        if k not in mtl["reflectance_mult"] or k not in mtl["reflectance_add"]:
            raise ValueError(f"band {name!r}: no REFLECTANCE_MULT/ADD_BAND_{k} in the MTL.")
        out[i] = (mtl["reflectance_mult"][k] * raw[i] + mtl["reflectance_add"][k]) / sin_e
    return out


# ----------------------------------------------------------------------------- windowed reads

class GeoTiffWindows:
    """Windowed reads of a GeoTIFF's first image, laid out (bands, rows, cols) whatever the
    file's planar configuration, through tifffile's zarr store: a window decodes only the TIFF
    tiles or strips it touches. Reads are serialised by a lock (one file handle)."""

    def __init__(self, path):
        import threading

        import tifffile
        import zarr

        self.path = str(path)
        self._tf = tifffile.TiffFile(path)
        try:
            page = self._tf.pages[0]
            series = self._tf.series[0]
            self.geotags = [(t.code, int(t.dtype), t.count, t.value, True)
                            for t in page.tags.values() if t.code in GEO_TAGS]
            self.description = str(page.tags[270].value) if 270 in page.tags else ""
            nod = page.tags[42113].value if 42113 in page.tags else None
            contig = page.planarconfig == 1 and page.samplesperpixel > 1
            shape = tuple(series.shape)
            self._store = series.aszarr()
            self._z = zarr.open(self._store, mode="r")
        except Exception:
            self._tf.close()
            raise
        if len(shape) == 2:
            self._layout, self.shape = "plane", (1, *shape)
        elif len(shape) == 3 and contig:
            self._layout, self.shape = "contig", (shape[2], shape[0], shape[1])
        elif len(shape) == 3:
            self._layout, self.shape = "planar", shape
        else:
            self.close()
            raise ValueError(f"{path}: image of shape {shape}; allowed: (rows, cols) or "
                             f"(bands, rows, cols).")
        self.dtype = np.dtype(self._z.dtype)
        self.nodata = None
        if nod is not None:
            with contextlib.suppress(ValueError):
                self.nodata = float(str(nod).strip().strip("\x00"))
        self._lock = threading.Lock()

    def read(self, r0, r1, c0, c1, bands=None) -> np.ndarray:
        """File values of rows r0:r1, cols c0:c1 (clipped to the image), (nb', h, w)."""
        b = slice(None) if bands is None else list(bands)
        with self._lock:
            if self._layout == "plane":
                return np.asarray(self._z[r0:r1, c0:c1])[None]
            if self._layout == "contig":
                a = np.asarray(self._z[r0:r1, c0:c1])
                return np.ascontiguousarray(np.moveaxis(a, -1, 0)[b])
            if bands is None:
                return np.asarray(self._z[:, r0:r1, c0:c1])
            return np.stack([np.asarray(self._z[j, r0:r1, c0:c1]) for j in bands])

    def close(self):
        with contextlib.suppress(Exception):
            self._store.close()
        self._tf.close()


@dataclasses.dataclass
class TiledScene:
    """A GeoTIFF scene read window by window: :class:`Scene` without the pixels in memory."""
    reader: GeoTiffWindows
    band_names: list[str] | None
    sensor: str | None
    geometry: dict
    geotags: list
    source: str
    notes: list[str]
    mtl: dict | None

    @property
    def shape(self) -> tuple[int, int, int]:
        return self.reader.shape

    def window(self, r0, r1, c0, c1, bands=None):
        """(TOA reflectance (nb', h, w) float64, NaN = nodata; saturated (h, w) bool) of a
        window, by the rule of :func:`read_scene`; ``saturated`` is over the bands read."""
        raw = self.reader.read(r0, r1, c0, c1, bands)
        toa, sat = _raw_to_toa(raw, mtl=self.mtl, band_names=self.band_names,
                               sensor=self.sensor, nodata=self.reader.nodata, bands=bands,
                               n_bands=self.shape[0])
        if sat is None:
            sat = np.zeros(toa.shape[1:], bool)
        return toa, sat

    def close(self):
        self.reader.close()


def open_scene_tiled(path, *, meta=None, sensor_default=None) -> TiledScene:
    """Like :func:`read_scene` for a GeoTIFF, but only the metadata is read now; pixels are
    read by window (:meth:`TiledScene.window`). Raises ValueError naming the problem."""
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"cannot read input {str(p)!r}: no such file.")
    if p.suffix.lower() not in (".tif", ".tiff"):
        raise ValueError(f"tiled processing reads GeoTIFF (.tif/.tiff); got {str(p)!r}; use "
                         f"--tile 0 for other formats.")
    geometry, sensor, band_names, notes, mtl = _scene_metadata(p, meta, sensor_default)
    try:
        reader = GeoTiffWindows(p)
    except ValueError:
        raise
    except Exception as e:  # tifffile's errors vary (TiffFileError, struct.error, ...)
        raise ValueError(f"cannot read input {str(p)!r} as a TIFF: {e}") from e
    band_names = band_names or _desc_bands(reader.description)
    if mtl is not None and np.issubdtype(reader.dtype, np.integer):
        if band_names is None:
            reader.close()
            raise ValueError("the MTL scaling needs the file's band names (crop.json, the TIFF "
                             "description or --bands).")
        if len(band_names) != reader.shape[0]:
            reader.close()
            raise ValueError(f"wrong band count: the file has {reader.shape[0]} bands but its "
                             f"metadata names {len(band_names)} ({','.join(band_names)}).")
    return TiledScene(reader=reader, band_names=band_names, sensor=sensor, geometry=geometry,
                      geotags=reader.geotags, source=str(p), notes=notes, mtl=mtl)


# ----------------------------------------------------------------------------- outputs

def preview_rgb(toa, sr, rgb_index, path):
    """Before | after PNG (same linear stretch, sRGB-ish gamma), atomic."""
    from PIL import Image

    def img(a):
        x = np.stack([a[i] for i in rgb_index], axis=-1)
        x = np.where(np.isfinite(x), x, 0.0)
        x = np.clip(x / 0.3, 0, 1) ** (1 / 2.2)
        return (x * 255 + 0.5).astype(np.uint8)

    both = np.concatenate([img(toa), np.full((toa.shape[1], 8, 3), 255, np.uint8), img(sr)],
                          axis=1)
    with atomic_path(path) as tmp:
        Image.fromarray(both).save(tmp, format="PNG")


def output_paths(output) -> dict:
    o = Path(output)
    stem = o.with_suffix("")
    return {"sr": o, "sigma": Path(f"{stem}_sigma{o.suffix}"),
            "flags": Path(f"{stem}_flags{o.suffix}") if o.suffix.lower() != ".exr" else None,
            "json": Path(f"{stem}_atmosphere.json")}


def write_outputs(output, sr, sigma, flags, band_names, summary, geotags=(), preview=None):
    """Write every output to temporary files first and move them in place only when all are
    complete, so that a failure leaves no output file (and no partial one)."""
    paths = output_paths(output)
    ext = paths["sr"].suffix.lower()
    if ext not in (".tif", ".tiff", ".exr"):
        raise ValueError(f"output {str(output)!r}: allowed extensions .tif/.tiff or .exr.")
    staged = []
    try:
        def stage(final, writer):
            tmp = final.parent / f".{final.name}.{os.getpid()}.staged{final.suffix}"
            writer(tmp)
            staged.append((tmp, final))

        if ext == ".exr":
            from ..io import write_exr
            nod = ~np.all(np.isfinite(sr), axis=0)
            ch = {}
            for i, n in enumerate(band_names):
                ch[f"{n}"] = np.where(nod, 0.0, sr[i])
                ch[f"{n}.sigma"] = np.where(nod, 0.0, sigma[i])
            ch["nodata"] = nod.astype(np.float32)
            ch["saturated"] = ((flags & 2) > 0).astype(np.float32)
            stage(paths["sr"], lambda t: write_exr(t, ch, metadata={"bands": ",".join(
                band_names), "units": "surface reflectance"}))
        else:
            stage(paths["sr"], lambda t: write_geotiff(
                t, sr.astype(np.float32), geotags=geotags, nodata="nan",
                description=json.dumps({"bands": list(band_names),
                                        "content": "surface reflectance (0-1)"})))
            stage(paths["sigma"], lambda t: write_geotiff(
                t, sigma.astype(np.float32), geotags=geotags, nodata="nan",
                description=json.dumps({"bands": list(band_names),
                                        "content": "surface reflectance 1-sigma"})))
            stage(paths["flags"], lambda t: write_geotiff(
                t, flags[None].astype(np.uint8), geotags=geotags,
                description="flags: 1 nodata, 2 saturated"))
        stage(paths["json"], lambda t: t.write_text(json.dumps(summary, indent=1) + "\n"))
        if preview is not None:
            fn, args = preview
            stage(Path(fn), lambda t: preview_rgb(*args, t))
        for tmp, final in staged:
            os.replace(tmp, final)
    except BaseException:
        for tmp, _ in staged:
            with contextlib.suppress(OSError):
                os.unlink(tmp)
        raise
    return paths
