"""pmastro.io: atomic writes, OpenEXR round trips, metadata, and the errors for bad input."""

import os
import stat

import jax.numpy as jnp
import numpy as np
import OpenEXR
import pytest

from pmastro.io import (
    DEFAULT_UNITS,
    atomic_path,
    atomic_save_npy,
    atomic_write,
    read_exr,
    read_spectral_exr,
    spectral_channel_names,
    write_exr,
    write_spectral_exr,
)

RNG = np.random.default_rng(0)
H, W = 6, 7


def _img(*shape):
    return RNG.standard_normal(shape).astype(np.float32)


def _listing(directory):
    return sorted(os.listdir(directory))


# ----------------------------------------------------------------------------- round trips


def test_rgb_array_round_trip_bitwise_with_inf(tmp_path):
    img = _img(H, W, 3)
    img[0, 0, 1] = np.inf
    img[1, 2, 0] = -np.inf
    img[2, 3, 2] = np.float32(1e-42)  # subnormal survives too
    path = tmp_path / "rgb.exr"
    write_exr(path, img, channel_names=["R", "G", "B"])
    channels, metadata = read_exr(path)
    assert list(channels) == ["R", "G", "B"]
    for k, c in enumerate("RGB"):
        assert channels[c].dtype == np.float32 and channels[c].shape == (H, W)
        assert channels[c].tobytes() == img[:, :, k].tobytes()
    assert metadata == {}
    assert _listing(tmp_path) == ["rgb.exr"]


@pytest.mark.parametrize("compression", ["none", "rle", "zips", "zip", "piz"])
def test_dict_round_trip_every_codec_bitwise(tmp_path, compression):
    chans = {"depth": _img(H, W), "A": _img(H, W), "x.y": _img(H, W)}
    path = tmp_path / "c.exr"
    write_exr(path, chans, compression=compression)
    back, _ = read_exr(path)
    assert list(back) == ["A", "depth", "x.y"]  # A after the colours, then alphabetical
    for n, a in chans.items():
        assert back[n].tobytes() == a.tobytes()


def test_spectral_round_trip_with_rgb_bitwise(tmp_path):
    wl = [400.0, 487.5, 550.0, 632.8, 1064.0]
    image, rgb = _img(H, W, 5), _img(H, W, 3)
    path = tmp_path / "spec.exr"
    write_spectral_exr(path, image, wl, rgb=rgb)
    image2, wl2, rgb2, metadata = read_spectral_exr(path)
    assert image2.dtype == np.float32 and image2.shape == (H, W, 5)
    assert image2.tobytes() == image.tobytes()
    assert rgb2 is not None and rgb2.tobytes() == rgb.tobytes()
    assert wl2.dtype == np.float64 and wl2.tolist() == wl
    assert metadata == {"units": DEFAULT_UNITS}
    channels, raw_meta = read_exr(path)
    assert list(channels) == [*spectral_channel_names(wl), "R", "G", "B"]
    assert raw_meta["wavelengths_nm"] == wl


def test_spectral_without_rgb_and_units(tmp_path):
    path = tmp_path / "s.exr"
    write_spectral_exr(path, _img(2, 3, 2), [500.0, 600.0], units="W m^-2 nm^-1")
    _, _, rgb, metadata = read_spectral_exr(path)
    assert rgb is None
    assert metadata == {"units": "W m^-2 nm^-1"}


def test_spectral_channel_names_sort_naturally_and_follow_layout():
    wl = [380.0, 550.0, 999.9994, 1000.5, 2500.125, 9999.9996]
    names = spectral_channel_names(wl)
    assert spectral_channel_names([550.0]) == ["S0.0550,000nm"]
    assert sorted(names) == names and len(set(names)) == len(names)
    assert names[-1] == "S0.10000,000nm" and names[0] == "S0.00380,000nm"
    assert spectral_channel_names([12000.0, 9000.0]) == ["S0.12000,000nm", "S0.09000,000nm"]


def test_wavelengths_exact_through_header(tmp_path):
    wl = [400.0 + 1e-9, 0.1 + 0.2 + 500, 700.0 / 3.0 + 400]  # not representable in 3 decimals
    path = tmp_path / "w.exr"
    write_spectral_exr(path, _img(2, 2, 3), wl)
    _, wl2, _, _ = read_spectral_exr(path)
    assert wl2.tolist() == wl


def test_wavelengths_from_names_when_header_missing(tmp_path):
    # A file from elsewhere: Fichet-style names, no wavelengths attribute, unsorted in the dict.
    path = tmp_path / "foreign.exr"
    a, b = _img(2, 2), _img(2, 2)
    write_exr(path, {"S0.700nm": a, "S0.450,5nm": b})
    image, wl, rgb, metadata = read_spectral_exr(path)
    assert wl.tolist() == [450.5, 700.0]
    assert image[..., 0].tobytes() == b.tobytes() and image[..., 1].tobytes() == a.tobytes()
    assert rgb is None and metadata == {}


def test_metadata_round_trip_exact_types(tmp_path):
    metadata = {
        "units": "W m^-2 sr^-1 nm^-1",
        "wavelengths_nm": [450.0, 550.1, 650.25],
        "observer": "CIE 1931 2°",
        "seed": 42,
        "negative": -(2**31),
        "exposure_s": 0.1,  # needs float64: a 32-bit EXR float would give 0.10000000149...
        "tiny": 5e-324,
        "np_float": np.float64(1.0 / 3.0),
        "np_int": np.int64(7),
        "empty": "",
        "np_str": np.str_("abc"),
        "nan": float("nan"),
    }
    path = tmp_path / "m.exr"
    write_exr(path, {"Y": _img(3, 3)}, metadata=metadata)
    _, back = read_exr(path)
    assert np.isnan(back.pop("nan"))
    expected = dict(metadata, np_float=1.0 / 3.0, np_int=7, np_str="abc")
    del expected["nan"]
    assert back == expected
    assert all(type(back[k]) is type(expected[k]) for k in expected)


def test_spectral_metadata_passes_back_unchanged(tmp_path):
    first, second = tmp_path / "a.exr", tmp_path / "b.exr"
    write_spectral_exr(first, _img(2, 2, 2), [500.0, 510.0], units="arb", metadata={"run": 3})
    image, wl, rgb, metadata = read_spectral_exr(first)
    write_spectral_exr(second, image, wl, rgb=rgb, metadata=metadata)
    assert read_spectral_exr(second)[3] == {"run": 3, "units": "arb"}


def test_jax_arrays_accepted(tmp_path):
    image = jnp.asarray(_img(H, W, 3), dtype=float)  # float64 under x64: cast to float32
    rgb = jnp.asarray(_img(H, W, 3))
    path = tmp_path / "j.exr"
    write_spectral_exr(path, image, jnp.array([450.0, 550.0, 650.0]), rgb=rgb)
    image2, wl2, rgb2, _ = read_spectral_exr(path)
    np.testing.assert_array_equal(image2, np.asarray(image, dtype=np.float32))
    np.testing.assert_array_equal(rgb2, np.asarray(rgb, dtype=np.float32))
    assert wl2.tolist() == [450.0, 550.0, 650.0]
    write_exr(path, {"Z": jnp.arange(12.0).reshape(3, 4)}, metadata={"scale": jnp.float32(2.0)})
    channels, metadata = read_exr(path)
    np.testing.assert_array_equal(channels["Z"], np.arange(12.0, dtype=np.float32).reshape(3, 4))
    assert metadata == {"scale": 2.0}


def test_integer_input_cast_to_float32(tmp_path):
    path = tmp_path / "i.exr"
    write_exr(path, {"n": np.arange(6, dtype=np.int16).reshape(2, 3)})
    assert read_exr(path)[0]["n"].tolist() == [[0.0, 1.0, 2.0], [3.0, 4.0, 5.0]]


def test_half_channels_are_widened(tmp_path):
    path = tmp_path / "half.exr"
    half = RNG.standard_normal((3, 4)).astype(np.float16)
    with OpenEXR.File({"type": OpenEXR.scanlineimage}, {"Y": half}) as f:
        f.write(str(path))
    channels, _ = read_exr(path)
    assert channels["Y"].dtype == np.float32
    np.testing.assert_array_equal(channels["Y"], half.astype(np.float32))


# ----------------------------------------------------------------------------- atomicity


class _Boom(RuntimeError):
    pass


def _failing_write(self, filename):
    """Create a partial file under the name OpenEXR was given, then fail."""
    with open(filename, "wb") as f:
        f.write(b"\x76\x2f\x31\x01partial")
    raise _Boom(f"disk full while writing {filename}")


def test_failed_write_leaves_nothing(tmp_path, monkeypatch):
    monkeypatch.setattr(OpenEXR.File, "write", _failing_write)
    with pytest.raises(_Boom, match="disk full"):
        write_exr(tmp_path / "new.exr", {"Y": _img(2, 2)})
    with pytest.raises(_Boom, match="disk full"):
        write_spectral_exr(tmp_path / "new.exr", _img(2, 2, 2), [500.0, 600.0])
    assert _listing(tmp_path) == []


def test_failed_overwrite_preserves_original(tmp_path, monkeypatch):
    path = tmp_path / "keep.exr"
    original = _img(3, 3)
    write_exr(path, {"Y": original}, metadata={"tag": "old"})
    before = path.read_bytes()
    monkeypatch.setattr(OpenEXR.File, "write", _failing_write)
    with pytest.raises(_Boom):
        write_exr(path, {"Y": _img(3, 3)}, metadata={"tag": "new"})
    assert path.read_bytes() == before
    assert _listing(tmp_path) == ["keep.exr"]
    monkeypatch.undo()
    assert read_exr(path)[0]["Y"].tobytes() == original.tobytes()


def test_temp_name_keeps_extension_and_directory(tmp_path):
    target = tmp_path / "out.exr"
    with atomic_path(target) as tmp:
        assert os.path.dirname(tmp) == str(tmp_path)
        name = os.path.basename(tmp)
        assert name.startswith(".out.exr.") and name.endswith(".tmp.exr")
        assert os.path.exists(tmp) and not target.exists()
        with open(tmp, "wb") as f:
            f.write(b"done")
    assert target.read_bytes() == b"done"
    assert _listing(tmp_path) == ["out.exr"]


def test_atomic_path_removes_temp_on_failure(tmp_path):
    target = tmp_path / "out.exr"
    target.write_bytes(b"old")
    with pytest.raises(KeyboardInterrupt), atomic_path(target) as tmp:
        with open(tmp, "wb") as f:
            f.write(b"half")
        raise KeyboardInterrupt  # BaseException too
    assert target.read_bytes() == b"old"
    assert _listing(tmp_path) == ["out.exr"]


def test_atomic_write_text_binary_and_failure(tmp_path):
    path = tmp_path / "log.txt"
    with atomic_write(path, "w") as f:
        name = os.path.basename(f.name)
        assert name.startswith(".log.txt.") and name.endswith(".tmp")
        f.write("λ = 550 nm\n")
    assert path.read_text(encoding="utf-8") == "λ = 550 nm\n"
    with pytest.raises(ValueError, match="boom"), atomic_write(path, "wb") as f:
        f.write(b"garbage")
        raise ValueError("boom")
    assert path.read_text(encoding="utf-8") == "λ = 550 nm\n"
    assert _listing(tmp_path) == ["log.txt"]


def test_atomic_write_permissions_like_open(tmp_path):
    fresh, existing = tmp_path / "fresh.bin", tmp_path / "existing.bin"
    with open(tmp_path / "reference.bin", "wb"):
        pass
    with atomic_write(fresh) as f:
        f.write(b"x")
    assert stat.S_IMODE(fresh.stat().st_mode) == stat.S_IMODE(
        (tmp_path / "reference.bin").stat().st_mode
    )
    existing.write_bytes(b"old")
    os.chmod(existing, 0o640)
    with atomic_write(existing) as f:
        f.write(b"new")
    assert stat.S_IMODE(existing.stat().st_mode) == 0o640


def test_atomic_write_follows_symlink(tmp_path):
    real = tmp_path / "real.bin"
    real.write_bytes(b"old")
    link = tmp_path / "link.bin"
    link.symlink_to(real)
    with atomic_write(link) as f:
        f.write(b"new")
    assert link.is_symlink() and real.read_bytes() == b"new"


def test_atomic_save_npy(tmp_path):
    a = _img(4, 5)
    path = tmp_path / "a.data"  # exactly this name: no ".npy" appended
    atomic_save_npy(path, jnp.asarray(a))
    assert _listing(tmp_path) == ["a.data"]
    np.testing.assert_array_equal(np.load(path), a)
    with pytest.raises(TypeError, match="object arrays"):
        atomic_save_npy(tmp_path / "o.npy", np.array([{}, 1], dtype=object))
    assert _listing(tmp_path) == ["a.data"]


def test_atomic_write_bad_mode(tmp_path):
    with pytest.raises(ValueError, match=r"mode='a' is not allowed"):
        with atomic_write(tmp_path / "x", "a"):
            pass
    with pytest.raises(ValueError, match="text modes only"):
        with atomic_write(tmp_path / "x", "wb", encoding="utf-8"):
            pass
    assert _listing(tmp_path) == []


# ----------------------------------------------------------------------------- errors


@pytest.mark.parametrize(
    ("channels", "kwargs", "error", "match"),
    [
        ({}, {}, ValueError, "channels is empty"),
        ({"Y": np.zeros((2, 2, 1))}, {}, ValueError, r"channels\['Y'\] must be 2-D \(H, W\)"),
        ({"Y": np.zeros(3)}, {}, ValueError, r"channels\['Y'\] must be 2-D"),
        ({"Y": np.zeros((0, 3))}, {}, ValueError, r"channels\['Y'\] is empty"),
        (
            {"Y": np.zeros((2, 3)), "Z": np.zeros((3, 2))},
            {},
            ValueError,
            r"channels\['Z'\] has shape \(3, 2\) but channels\['Y'\] has shape \(2, 3\)",
        ),
        (
            {"Y": np.array([[0.0, np.nan]])},
            {},
            ValueError,
            r"channels\['Y'\] contains NaN \(first at pixel y=0, x=1\)",
        ),
        ({"Y": np.array([[1e39]])}, {}, ValueError, r"channels\['Y'\]=.*beyond the float32 range"),
        ({"Y": np.zeros((2, 2), complex)}, {}, TypeError, r"channels\['Y'\] must hold real"),
        ({"Y": np.array([["a"]])}, {}, TypeError, r"channels\['Y'\] must hold real"),
        ({3: np.zeros((2, 2))}, {}, TypeError, "channel name 3 must be a str"),
        ({"": np.zeros((2, 2))}, {}, ValueError, "channel name '' is not allowed"),
        (np.zeros((2, 2)), {}, ValueError, r"channels must be a dict .* got an array of shape"),
        (np.zeros((2, 2, 3)), {}, ValueError, "channel_names .* is required"),
        (
            np.zeros((2, 2, 3)),
            {"channel_names": ["R", "G"]},
            ValueError,
            r"len\(channel_names\)=2 does not match .* channels.shape\[2\]=3",
        ),
        (
            np.zeros((2, 2, 2)),
            {"channel_names": ["R", "R"]},
            ValueError,
            r"channel_names must be unique, got duplicates \['R'\]",
        ),
        (np.zeros((2, 2, 1)), {"channel_names": "R"}, TypeError, "channel_names must be a list"),
        ({"Y": np.zeros((2, 2))}, {"channel_names": ["Y"]}, ValueError, "channel_names is only"),
        ({"Y": np.zeros((2, 2))}, {"compression": "dwaa"}, ValueError, "compression='dwaa'"),
    ],
)
def test_write_exr_errors(tmp_path, channels, kwargs, error, match):
    with pytest.raises(error, match=match):
        write_exr(tmp_path / "bad.exr", channels, **kwargs)
    assert _listing(tmp_path) == []


@pytest.mark.parametrize(
    ("metadata", "error", "match"),
    [
        ({"flag": True}, TypeError, r"metadata\['flag'\]=True is a bool"),
        ({"obj": None}, TypeError, r"metadata\['obj'\] has type NoneType"),
        ({"vec": [1.0, 2.0]}, TypeError, r"metadata\['vec'\] has type list"),
        ({"big": 2**31}, ValueError, r"metadata\['big'\]=2147483648 does not fit"),
        ({"units": 3}, TypeError, r"metadata\['units'\] must be a str"),
        ({"wavelengths_nm": [500.0, -1.0]}, ValueError, r"metadata\['wavelengths_nm'\]\[1\]"),
        ({"wavelengths_nm": "500"}, TypeError, r"metadata\['wavelengths_nm'\] must be a seq"),
        ({"wavelengths_nm": []}, ValueError, r"metadata\['wavelengths_nm'\] is empty"),
        ({"channels": "x"}, ValueError, "metadata key 'channels' is reserved"),
        ({"compression": "x"}, ValueError, "metadata key 'compression' is reserved"),
        ({7: "x"}, TypeError, "metadata key 7 must be a str"),
        ({"a" * 256: "x"}, ValueError, "metadata key 'a+' is not allowed"),
        ("units=nm", TypeError, "metadata must be a dict"),
    ],
)
def test_write_exr_metadata_errors(tmp_path, metadata, error, match):
    with pytest.raises(error, match=match):
        write_exr(tmp_path / "bad.exr", {"Y": np.zeros((2, 2))}, metadata=metadata)
    assert _listing(tmp_path) == []


@pytest.mark.parametrize(
    ("image", "wavelengths", "kwargs", "error", "match"),
    [
        (np.zeros((2, 2)), [500.0], {}, ValueError, r"image must be 3-D \(H, W, n_wl\)"),
        (np.zeros((2, 0, 1)), [500.0], {}, ValueError, "image is empty"),
        (
            np.zeros((2, 2, 3)),
            [500.0, 600.0],
            {},
            ValueError,
            r"len\(wavelengths_nm\)=2 does not match .* image.shape\[2\]=3",
        ),
        (np.zeros((2, 2, 2)), [[500.0, 600.0]], {}, ValueError, "wavelengths_nm must be 1-D"),
        (np.zeros((2, 2, 2)), [500.0, 0.0], {}, ValueError, r"wavelengths_nm\[1\]=.*0.0"),
        (np.zeros((2, 2, 2)), [500.0, np.inf], {}, ValueError, r"wavelengths_nm\[1\]=.*inf"),
        (
            np.zeros((2, 2, 2)),
            [600.0, 500.0],
            {},
            ValueError,
            r"strictly increasing, got wavelengths_nm\[0\]=600.0 >= wavelengths_nm\[1\]=500.0",
        ),
        (
            np.zeros((2, 2, 2)),
            [500.0, 500.0001],
            {},
            ValueError,
            "closer than 0.001 nm and would share the channel name 'S0.0500,000nm'",
        ),
        (
            np.zeros((2, 2, 2)),
            [500.0, 600.0],
            {"rgb": np.zeros((2, 2))},
            ValueError,
            r"rgb must have shape \(H, W, 3\) = \(2, 2, 3\) .* got shape \(2, 2\)",
        ),
        (
            np.zeros((2, 2, 1)),
            [500.0],
            {"units": "a", "metadata": {"units": "b"}},
            ValueError,
            "units='a' contradicts metadata",
        ),
        (np.zeros((2, 2, 1)), [500.0], {"units": 1.0}, TypeError, "units must be a str"),
        (
            np.zeros((2, 2, 1)),
            [500.0],
            {"metadata": {"wavelengths_nm": [500.0]}},
            ValueError,
            r"metadata\['wavelengths_nm'\] is set from the wavelengths_nm argument",
        ),
        (
            np.array([[[np.nan]]]),
            [550.0],
            {},
            ValueError,
            r"channels\['S0.0550,000nm'\] contains NaN",
        ),
    ],
)
def test_write_spectral_exr_errors(tmp_path, image, wavelengths, kwargs, error, match):
    with pytest.raises(error, match=match):
        write_spectral_exr(tmp_path / "bad.exr", image, wavelengths, **kwargs)
    assert _listing(tmp_path) == []


def test_read_missing_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.exr"):
        read_exr(tmp_path / "nope.exr")
    with pytest.raises(FileNotFoundError, match="nope.exr"):
        read_spectral_exr(tmp_path / "nope.exr")


def test_read_not_exr(tmp_path):
    path = tmp_path / "fake.exr"
    path.write_text("P6 not an image")
    with pytest.raises(ValueError, match="fake.exr' is not an OpenEXR file"):
        read_exr(path)
    np.save(tmp_path / "array.npy", np.zeros(3))
    with pytest.raises(ValueError, match="is not an OpenEXR file"):
        read_spectral_exr(tmp_path / "array.npy")


def test_read_truncated_exr(tmp_path):
    path = tmp_path / "t.exr"
    write_exr(path, {"Y": RNG.standard_normal((400, 300))}, compression="none")
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match="could not be read as OpenEXR"):
        read_exr(path)


def test_read_spectral_rejects_non_spectral_files(tmp_path):
    plain = tmp_path / "plain.exr"
    write_exr(plain, _img(2, 2, 3), channel_names=["R", "G", "B"])
    with pytest.raises(ValueError, match="has no spectral channels"):
        read_spectral_exr(plain)
    partial = tmp_path / "partial.exr"
    write_exr(partial, {"S0.0500,000nm": _img(2, 2), "R": _img(2, 2)})
    with pytest.raises(ValueError, match=r"has channels \['R'\] but not all of R, G, B"):
        read_spectral_exr(partial)
    extra = tmp_path / "extra.exr"
    write_exr(extra, {"S0.0500,000nm": _img(2, 2), "depth": _img(2, 2)})
    with pytest.raises(ValueError, match=r"has channels \['depth'\] besides the spectral"):
        read_spectral_exr(extra)


def test_read_rejects_uint_channels(tmp_path):
    path = tmp_path / "id.exr"
    ids = np.arange(4, dtype=np.uint32).reshape(2, 2)
    with OpenEXR.File({"type": OpenEXR.scanlineimage}, {"id": ids}) as f:
        f.write(str(path))
    with pytest.raises(ValueError, match="channel 'id' has pixel type uint32"):
        read_exr(path)
