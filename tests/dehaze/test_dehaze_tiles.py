"""Tiled ``pmastro dehaze`` (pmastro.dehaze._tiles): the same result as the in-memory path,
exact dark-object percentiles, no seams, atomic outputs, named errors for bad ``--tile``."""

import argparse
import json

import jax
import numpy as np
import pytest
import tifffile
from _dehaze_common import GEO, bands4_fixture, lut4_fixture  # noqa: F401

from pmastro.cli import main as pmastro_main
from pmastro.dehaze import _tiles as tiles
from pmastro.dehaze import dark_statistics, forward
from pmastro.dehaze._io import open_scene_tiled, read_geotiff, read_scene

pytestmark = pytest.mark.skipif(not jax.config.jax_enable_x64, reason="float64 tables")

NAMES = ["B02", "B03", "B04", "B08"]
N = 192


def _scene_tif(path, lut, *, contig=False, seed=0):
    """A hazy 192^2 S2-like scene (uint16, x1e4) with nodata, one-band nodata and saturation."""
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:N, 0:N] / N
    land = 1 + 0.4 * np.sin(2 * np.pi * (2 * x + y)) * np.cos(2 * np.pi * 3 * y)
    rho = np.array([0.05, 0.08, 0.07, 0.3])[:, None, None] * land * (1 + 0.03 * rng.random(
        (4, N, N)))
    rho[:, 100:140, 30:90] = np.array([0.012, 0.018, 0.012, 0.01])[:, None, None]  # water
    toa = np.asarray(forward(rho, lut.terms(0.25, 1.3, *GEO)))
    toa = toa + 0.002 * rng.normal(size=toa.shape)
    raw = np.clip(np.round(toa * 1e4), 1, 60000).astype(np.uint16)
    raw[:, 5, 7] = 65535          # nodata in all bands
    raw[2, 64, 64] = 65535        # nodata in one band, on a tile corner
    raw[1, 127, 128] = 65534      # saturated
    raw[:, 150:153, 10:14] = 65535
    kw = dict(photometric="minisblack", description=json.dumps({"bands": NAMES}),
              metadata=None, extratags=[(42113, 2, 0, "65535", True)])
    if contig:
        tifffile.imwrite(path, np.moveaxis(raw, 0, -1), planarconfig="contig", tile=(48, 48),
                         compression="zlib", **kw)
    else:  # strips
        tifffile.imwrite(path, raw, planarconfig="separate", **kw)
    return path


def _cli(src, out, *extra):
    return pmastro_main(["dehaze", str(src), "-o", str(out), "--sensor", "sentinel2_msi",
                         "--sun-zenith", str(GEO[0]), "--view-zenith", str(GEO[1]),
                         "--relative-azimuth", str(GEO[2]), "--steps", "30", "--quiet",
                         *extra])


@pytest.fixture(name="same_lut")
def same_lut_fixture(lut4, monkeypatch):
    """Both paths get the session table instead of building one (saves a minute per run)."""
    from pmastro.dehaze import _pipeline
    monkeypatch.setattr(_pipeline, "build_lut", lambda *a, **k: lut4)
    monkeypatch.setattr(tiles, "build_lut", lambda *a, **k: lut4)
    return lut4


def _jumps(a, tile, ok):
    """(max |jump| across tile borders, max |jump| inside tiles) of (bands, H, W), over pairs
    of neighbours that are both ``ok`` (unflagged: a saturated pixel is no reflectance)."""
    dy = np.abs(np.diff(a, axis=1))  # dy[:, i] = a[:, i + 1] - a[:, i]
    dx = np.abs(np.diff(a, axis=2))
    dy[:, ~(ok[1:] & ok[:-1])] = np.nan
    dx[:, ~(ok[:, 1:] & ok[:, :-1])] = np.nan
    by = (np.arange(a.shape[1] - 1) + 1) % tile == 0
    bx = (np.arange(a.shape[2] - 1) + 1) % tile == 0
    border = max(np.nanmax(dy[:, by]), np.nanmax(dx[:, :, bx]))
    inside = max(np.nanmax(dy[:, ~by]), np.nanmax(dx[:, :, ~bx]))
    return border, inside


def test_tiled_cli_equals_untiled_and_has_no_seams(tmp_path, same_lut):
    src = _scene_tif(tmp_path / "toa.tif", same_lut)
    (tmp_path / "u").mkdir()
    (tmp_path / "t").mkdir()
    for d, t in (("u", "0"), ("t", "64")):
        assert _cli(src, tmp_path / d / "sr.tif", "--tile", t, "--preview",
                    str(tmp_path / d / "p.png")) == 0
    from PIL import Image
    pu, pt = (np.asarray(Image.open(tmp_path / d / "p.png")) for d in "ut")
    assert pu.shape == pt.shape == (N, 2 * N + 8, 3) and np.array_equal(pu, pt)
    for name in ("sr.tif", "sr_sigma.tif", "sr_flags.tif"):
        u, tags_u, desc_u, _ = read_geotiff(tmp_path / "u" / name)
        t, tags_t, desc_t, _ = read_geotiff(tmp_path / "t" / name)
        assert u.shape == t.shape and u.dtype == t.dtype and desc_u == desc_t
        if u.dtype.kind == "f":
            assert np.array_equal(np.isnan(u), np.isnan(t))
            assert np.nanmax(np.abs(u.astype(float) - t)) <= 1e-6
        else:
            assert np.array_equal(u, t)
    with tifffile.TiffFile(tmp_path / "t" / "sr.tif") as tf:
        assert tf.pages[0].is_tiled and tf.pages[0].tilewidth == 64
    ju = json.loads((tmp_path / "u" / "sr_atmosphere.json").read_text())
    jt = json.loads((tmp_path / "t" / "sr_atmosphere.json").read_text())
    assert jt["tiling"]["tile_px"] == 64 and "tiling" not in ju
    np.testing.assert_allclose(jt["dark_object_toa"], ju["dark_object_toa"], rtol=1e-12)
    assert jt["aod_550"] == pytest.approx(ju["aod_550"], abs=1e-9)
    assert jt["n_nodata_pixels"] == ju["n_nodata_pixels"] == 1 + 1 + 12
    assert jt["n_saturated_pixels"] == ju["n_saturated_pixels"] == 1
    # seams: a jump across tile borders is no larger than between neighbours inside tiles
    sr, *_ = read_geotiff(tmp_path / "t" / "sr.tif")
    ok = read_geotiff(tmp_path / "t" / "sr_flags.tif")[0][0] == 0
    border, inside = _jumps(sr.astype(float), 64, ok)
    assert border <= inside
    # ... and the statistic sees a seam when there is one (an offset of one tile)
    bad = sr.astype(float)
    bad[:, 64:128, 64:128] += 2 * inside
    assert _jumps(bad, 64, ok)[0] > _jumps(bad, 64, ok)[1]


def test_dark_statistics_tiled_equals_whole_image(tmp_path, lut4):
    """Box filter with halos + exact percentile == dark_statistics on the whole image; on a
    pixel-interleaved, tiled input with tiles that do not divide the image."""
    src = _scene_tif(tmp_path / "toa.tif", lut4, contig=True, seed=3)
    whole = read_scene(src, sensor_default="sentinel2_msi")
    ok = np.all(np.isfinite(whole.toa), axis=0) & ~whole.saturated
    ref = dark_statistics(whole.toa, valid=ok, noise_sd=0.002, percentile=1.0)
    sc = open_scene_tiled(src, sensor_default="sentinel2_msi")
    try:
        box = tiles.box_array(sc, 80)
        got = tiles.dark_statistics_tiled(box, noise_sd=0.002, percentile=1.0)
        full = box.compute(scheduler="threads")
    finally:
        sc.close()
    assert got.n_valid == ref.n_valid
    np.testing.assert_allclose(got.value, ref.value, rtol=1e-13, atol=0)
    np.testing.assert_array_equal(got.sigma_obs, ref.sigma_obs)
    flags = full[-1].astype(np.uint8)
    assert np.array_equal(flags & 1, ~np.all(np.isfinite(whole.toa), axis=0))
    assert np.array_equal((flags & 2) > 0, whole.saturated)


@pytest.mark.parametrize("cap", [3, 50, 10**6])
def test_exact_percentile_is_numpy_bit_for_bit(monkeypatch, cap):
    """Chunks of any size (empty ones too), ties, and refinement forced by a small cap."""
    monkeypatch.setattr(tiles, "CAP", cap)
    rng = np.random.default_rng(cap)
    for trial in range(12):
        sizes = rng.integers(0, 700, size=rng.integers(1, 7))
        chunks = [rng.lognormal(size=(3, m)) * 10.0 ** rng.integers(-3, 3) for m in sizes]
        if trial % 3 == 0:
            chunks = [np.round(c, 1) for c in chunks]
        allv = np.concatenate(chunks, axis=1)
        if allv.shape[1] == 0:
            continue
        q = [1.0, 0.0, 100.0, 50.0, float(rng.uniform(0, 100))][trial % 5]
        ref = np.array([np.percentile(v, q) for v in allv])
        assert np.array_equal(tiles.exact_percentile(chunks, q), ref), (trial, q)


def test_failure_or_ctrl_c_leaves_no_output(tmp_path, same_lut, monkeypatch):
    src = _scene_tif(tmp_path / "toa.tif", same_lut)
    out = tmp_path / "o"
    out.mkdir()
    calls = []

    def broken(*a, **k):  # a read error in a Dask task while the flags file is written
        calls.append(1)
        if len(calls) > 4:
            raise RuntimeError("disk on fire")
        return real(*a, **k)

    real = tiles._box_block
    monkeypatch.setattr(tiles, "_box_block", broken)
    with pytest.raises(RuntimeError, match="disk on fire"):
        _cli(src, out / "sr.tif", "--tile", "64")
    assert len(calls) > 4 and list(out.iterdir()) == []
    monkeypatch.setattr(tiles, "_box_block", real)
    # Ctrl-C once the flags file is written: the old outputs stay as they were
    (out / "sr.tif").write_bytes(b"old")
    sc = open_scene_tiled(src, sensor_default="sentinel2_msi")
    from pmastro.dehaze import load_sensor

    def interrupt(msg):
        if msg.startswith("  dark objects"):
            raise KeyboardInterrupt

    try:
        with pytest.raises(KeyboardInterrupt):
            tiles.dehaze_tiled(sc, load_sensor("sentinel2_msi").select(NAMES), GEO,
                               out / "sr.tif", tile=64, n_steps=30, say=interrupt)
    finally:
        sc.close()
    assert sorted(p.name for p in out.iterdir()) == ["sr.tif"]
    assert (out / "sr.tif").read_bytes() == b"old"


@pytest.mark.parametrize("value,msg", [
    ("100", r"--tile=100: allowed 0 \(untiled\) or a multiple of 16 in \[64, 16384\]"),
    ("-64", r"--tile=-64: allowed 0"),
    ("32", r"--tile=32: allowed 0"),
    ("20000", r"--tile=20000: allowed 0"),
    ("big", r"--tile='big': allowed 0"),
])
def test_bad_tile_values_are_named(tmp_path, capsys, value, msg):
    src = tmp_path / "toa.tif"
    tifffile.imwrite(src, np.full((4, 16, 16), 500, np.uint16), planarconfig="separate",
                     photometric="minisblack")
    (tmp_path / "o").mkdir()
    rc = _cli(src, tmp_path / "o" / "sr.tif", "--tile", value)
    err = capsys.readouterr().err
    assert rc == 2 and __import__("re").search(msg, err) and "Traceback" not in err
    assert list((tmp_path / "o").iterdir()) == []


def test_tiled_needs_geotiff_in_and_out(tmp_path, capsys):
    from PIL import Image

    png = tmp_path / "rgb.png"
    Image.fromarray(np.full((16, 16, 3), 90, np.uint8)).save(png)
    tif = tmp_path / "toa.tif"
    tifffile.imwrite(tif, np.full((4, 16, 16), 500, np.uint16), planarconfig="separate",
                     photometric="minisblack")
    (tmp_path / "o").mkdir()
    assert _cli(png, tmp_path / "o" / "sr.tif", "--tile", "64") == 2
    assert "tiled processing reads GeoTIFF" in capsys.readouterr().err
    assert _cli(tif, tmp_path / "o" / "sr.exr", "--tile", "64") == 2
    assert "tiled processing writes GeoTIFF" in capsys.readouterr().err
    assert list((tmp_path / "o").iterdir()) == []
    with pytest.raises(ValueError, match="--tile=True"):
        tiles.check_tile(True)


def test_automatic_switch_above_threshold(tmp_path, monkeypatch):
    from pmastro.dehaze.cli import _choose_tile

    src = tmp_path / "toa.tif"
    tifffile.imwrite(src, np.full((4, 64, 80), 500, np.uint16), planarconfig="separate",
                    photometric="minisblack")
    ns = lambda **k: argparse.Namespace(**{"input": str(src), "output": str(tmp_path / "o.tif"),
                                           "tile": None, **k})
    assert _choose_tile(ns()) == 0
    assert _choose_tile(ns(tile="0")) == 0 and _choose_tile(ns(tile="128")) == 128
    monkeypatch.setattr(tiles, "AUTO_TILE_PIXELS", 64 * 80 - 1)
    assert _choose_tile(ns()) == tiles.DEFAULT_TILE
    assert _choose_tile(ns(output=str(tmp_path / "o.exr"))) == 0  # EXR: in memory


@pytest.mark.slow
def test_8192_scene_peak_memory_under_4gb(tmp_path):
    """The benchmark's full run: 8192^2 x 4 bands tiled in a fresh process, < 4 GB peak RSS,
    a 1024^2 crop equal to the untiled pipeline within 1e-6, no seam."""
    from pmastro.bench import dehaze_tiles as bench

    src = bench.make_scene(tmp_path / "toa.tif", 8192)
    out = tmp_path / "sr.tif"
    rc, _, rss, err = bench.run_cli([str(src), "-o", str(out), "--tile", "1024", "--sensor",
                                     "sentinel2_msi", "--band-integration", "1", "--quiet"])
    assert rc == 0, err
    assert rss < 4e9
    res, _ = bench.crop_check(src, out, 3584, 3584, 1024)
    assert res["sr"][0] <= 1e-6 and res["sigma"][0] <= 1e-6 and res["sr"][1]
    border, inside = bench.seam_stats(out, 1024)
    assert np.all(border <= inside)
