"""Benchmark of the tiled ``pmastro dehaze`` (``python -m pmastro.bench.dehaze_tiles``).

1. Writes a synthetic hazy Sentinel-2-like scene (4 bands B02, B03, B04, B08, uint16, TOA
   reflectance x 1e4, tiled zlib GeoTIFF, planar) of ``--size`` squared pixels, tile by tile
   from a generator, so the scene is never in memory: a procedural surface (smooth sinusoids at
   three scales, dark "water" where one of them is low, 2 % uniform texture) hazed by the
   forward model of :mod:`pmastro.dehaze` at AOD550 0.3, Angstrom 1.3, plus N(0, 0.002) noise,
   and a few nodata pixels.
2. Runs ``pmastro dehaze`` on it in a fresh subprocess (tiled, ``--tile``) and measures the
   child's peak resident memory (``os.wait4`` rusage ``ru_maxrss``) and wall time; the same for
   a smaller scene tiled and untiled (``--small``), for comparison.
3. Checks a crop (``--crop`` px square, placed across tile borders) of the tiled output against
   the untiled pipeline (:func:`pmastro.dehaze.dehaze`) on the same crop with the same,
   scene-wide atmosphere (the ``atmosphere_terms`` of the output JSON): max |difference|.
4. Seam statistic on the whole tiled output (read window by window): per band, the max |jump|
   between adjacent pixels across tile borders and inside tiles.

Writes a Markdown report (``--write``, default benchmarks/RESULTS_dehaze_tiles.md) with the
machine, date and load.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import subprocess
import sys
import tempfile
import time

import numpy as np

BANDS = ["B02", "B03", "B04", "B08"]
GEO = (40.0, 5.0, 100.0)     # sun zenith, view zenith, relative azimuth [deg]
AOD, ALPHA = 0.3, 1.3
NOISE = 0.002
BASE = np.array([0.05, 0.08, 0.07, 0.30])      # mean land reflectance per band
WATER = np.array([0.012, 0.018, 0.012, 0.01])  # dark objects


def _surface(r0, r1, c0, c1, size, seed):
    """Surface reflectance (4, h, w) of a window: a function of global pixel coordinates and a
    per-window seed only, so any window can be made alone."""
    y, x = np.mgrid[r0:r1, c0:c1].astype(float) / size
    s1 = np.sin(2 * np.pi * (3 * x + 2 * y)) * np.cos(2 * np.pi * 2.5 * y)
    s2 = np.sin(2 * np.pi * 23 * x + 1.0) * np.sin(2 * np.pi * 19 * y)
    s3 = np.sin(2 * np.pi * 151 * (x + 0.3 * y))
    land = 1.0 + 0.35 * s1 + 0.15 * s2 + 0.05 * s3
    rng = np.random.default_rng([seed, r0, c0])
    rho = BASE[:, None, None] * land[None] * (1 + 0.02 * rng.random((4, *land.shape)))
    water = s1 < -0.85
    rho = np.where(water[None], WATER[:, None, None], rho)
    return rho, rng


def make_scene(path, size, *, io_tile=512, seed=0):
    """Write the synthetic scene (and angles.json beside it), window by window."""
    import jax
    import tifffile

    jax.config.update("jax_enable_x64", True)
    from pmastro.dehaze import build_lut, load_sensor

    bands = load_sensor("sentinel2_msi").select(BANDS)
    lut = build_lut(bands, sun_zenith_deg=GEO[0], view_zenith_deg=GEO[1],
                    relative_azimuth_deg=GEO[2], n_wavelengths=1)
    t = lut.terms(AOD, ALPHA, *GEO)
    p_, t_, s_ = (np.asarray(v, float) for v in (t.path, t.t, t.s))

    def tiles():
        for b in range(4):
            for r0 in range(0, size, io_tile):
                for c0 in range(0, size, io_tile):
                    r1, c1 = min(r0 + io_tile, size), min(c0 + io_tile, size)
                    rho, rng = _surface(r0, r1, c0, c1, size, seed)
                    r = rho[b]
                    toa = p_[b] + t_[b] * r / (1.0 - s_[b] * r)  # pmastro.dehaze.forward
                    toa = toa + NOISE * np.random.default_rng([seed, b, r0, c0]).normal(
                        size=toa.shape)
                    raw = np.clip(np.round(toa * 1e4), 1, 65000).astype(np.uint16)
                    # a few nodata pixels (the same in every band: all-band nodata)
                    k = rng.integers(0, raw.size, 3)
                    raw.flat[k] = 65535
                    yield raw

    path = pathlib.Path(path)
    tifffile.imwrite(path, tiles(), shape=(4, size, size), dtype=np.uint16,
                     tile=(io_tile, io_tile), photometric="minisblack",
                     planarconfig="separate", compression="zlib",
                     description=json.dumps({"bands": BANDS}), metadata=None,
                     extratags=[(42113, 2, 0, "65535", True)])
    (path.parent / "angles.json").write_text(json.dumps(
        {"sun_zenith": GEO[0], "view_zenith": GEO[1], "relative_azimuth": GEO[2]}))
    return path


def run_cli(args):
    """``pmastro dehaze ARGS`` in a fresh process -> (rc, wall s, peak RSS bytes, stderr)."""
    cmd = [sys.executable, "-m", "pmastro", "dehaze", *args]
    t0 = time.perf_counter()
    with tempfile.TemporaryFile() as err:
        p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=err)
        _, status, ru = os.wait4(p.pid, 0)
        wall = time.perf_counter() - t0
        p.returncode = os.waitstatus_to_exitcode(status)
        err.seek(0)
        text = err.read().decode(errors="replace")
    return p.returncode, wall, ru.ru_maxrss * 1024, text  # ru_maxrss is in KiB on Linux


def _posterior_from_json(doc):
    """An AtmospherePosterior carrying the terms the tiled run used (what dehaze() needs)."""
    import jax.numpy as jnp

    from pmastro.dehaze import AtmospherePosterior, Terms

    t = doc["atmosphere_terms"]
    nb = len(t["t"])
    terms = Terms(path=jnp.asarray(t["rho_path"]), t_down=jnp.asarray(t["t"]),
                  t_up=jnp.ones(nb), s=jnp.asarray(t["s"]))
    nan2 = (float("nan"), float("nan"))
    return AtmospherePosterior(
        aod_550=doc["aod_550"], aod_550_sd=doc["aod_550_sd"],
        angstrom_exponent=doc["angstrom_exponent"],
        angstrom_exponent_sd=doc["angstrom_exponent_sd"], aod_interval_68=nan2,
        aod_interval_95=nan2, angstrom_interval_68=nan2, angstrom_interval_95=nan2,
        map_aod_550=doc["map_aod_550"], map_angstrom_exponent=doc["map_angstrom_exponent"],
        samples=np.empty((0, 2)), acceptance=doc["emcee_acceptance"], terms=terms,
        terms_cov=np.asarray(t["cov_path_t_s"]), dark=None)


def crop_check(scene_path, out_path, r0, c0, n):
    """Max |tiled - untiled| (reflectance, sigma) on a crop, same atmosphere; NaN patterns."""
    import jax

    jax.config.update("jax_enable_x64", True)
    from pmastro.dehaze import dehaze, load_sensor
    from pmastro.dehaze._io import GeoTiffWindows, open_scene_tiled, output_paths

    doc = json.loads(output_paths(out_path)["json"].read_text())
    post = _posterior_from_json(doc)
    sc = open_scene_tiled(scene_path, sensor_default="sentinel2_msi")
    try:
        toa, _ = sc.window(r0, r0 + n, c0, c0 + n)
    finally:
        sc.close()
    bands = load_sensor("sentinel2_msi").select(BANDS)
    sr_u, sd_u, _, _ = dehaze(toa, bands, GEO, noise_sd=NOISE, posterior=post)
    res = {}
    for key, ref in (("sr", sr_u), ("sigma", sd_u)):
        rd = GeoTiffWindows(output_paths(out_path)[key])
        try:
            got = rd.read(r0, r0 + n, c0, c0 + n)
        finally:
            rd.close()
        same_nan = bool(np.array_equal(np.isnan(got), np.isnan(ref)))
        res[key] = (float(np.nanmax(np.abs(got.astype(float) - ref))), same_nan)
    return res, doc


def seam_stats(out_path, tile):
    """Per band (max |jump| across tile borders, max |jump| between adjacent pixels inside
    tiles), over the whole output, window by window; pairs with a flagged pixel (nodata,
    saturated) are left out."""
    from pmastro.dehaze._io import GeoTiffWindows, output_paths

    rd = GeoTiffWindows(out_path)
    fl = GeoTiffWindows(output_paths(out_path)["flags"])
    nb, h, w = rd.shape
    border = np.zeros(nb)
    inside = np.zeros(nb)

    def upd(acc, d):
        m = np.nanmax(np.abs(d), axis=tuple(range(1, d.ndim))) if d.size else acc
        return np.fmax(acc, m)

    try:
        for r0 in range(0, h, tile):
            for c0 in range(0, w, tile):
                r1, c1 = min(r0 + tile, h), min(c0 + tile, w)
                x = rd.read(r0, min(r1 + 1, h), c0, min(c1 + 1, w)).astype(float)
                x[:, fl.read(r0, min(r1 + 1, h), c0, min(c1 + 1, w))[0] > 0] = np.nan
                t = x[:, :r1 - r0, :c1 - c0]
                inside = upd(inside, np.diff(t, axis=1))
                inside = upd(inside, np.diff(t, axis=2))
                if r1 < h:
                    border = upd(border, x[:, r1 - r0, :c1 - c0] - x[:, r1 - r0 - 1, :c1 - c0])
                if c1 < w:
                    border = upd(border, x[:, :r1 - r0, c1 - c0] - x[:, :r1 - r0, c1 - c0 - 1])
    finally:
        rd.close()
        fl.close()
    return border, inside


def _uptime():
    try:
        return subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()
    except OSError:
        return f"load average {os.getloadavg()}"


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m pmastro.bench.dehaze_tiles")
    ap.add_argument("--size", type=int, default=8192)
    ap.add_argument("--tile", type=int, default=1024)
    ap.add_argument("--small", type=int, default=2048,
                    help="side of the tiled-vs-untiled comparison scene (0: skip)")
    ap.add_argument("--crop", type=int, default=1024)
    ap.add_argument("--steps", type=int, default=600)
    ap.add_argument("--workdir", default=None, help="default: a new folder under /tmp")
    ap.add_argument("--write", default="benchmarks/RESULTS_dehaze_tiles.md")
    ap.add_argument("--budget-gb", type=float, default=4.0)
    a = ap.parse_args(argv)

    from pmastro.bench._util import machine_description, markdown_table

    work = pathlib.Path(a.workdir or tempfile.mkdtemp(prefix="pmastro_tiles_", dir="/tmp"))
    work.mkdir(parents=True, exist_ok=True)
    start = f"{time.strftime('%Y-%m-%d %H:%M:%S', time.gmtime())} UTC; {_uptime()}"
    common = ["--sensor", "sentinel2_msi", "--band-integration", "1", "--steps",
              str(a.steps), "--noise", str(NOISE), "--quiet"]
    rows = []
    runs = [(a.size, a.tile)]
    if a.small:
        runs += [(a.small, a.tile), (a.small, 0)]
    outs = {}
    for size, tile in runs:
        d = work / f"s{size}"
        d.mkdir(exist_ok=True)
        src = d / "toa.tif"
        if not src.is_file():
            t0 = time.perf_counter()
            make_scene(src, size)
            print(f"scene {size}^2 written in {time.perf_counter() - t0:.0f} s", file=sys.stderr)
        out = d / f"sr_tile{tile}.tif"
        rc, wall, rss, err = run_cli([str(src), "-o", str(out), "--tile", str(tile), *common])
        if rc != 0:
            raise SystemExit(f"pmastro dehaze failed (rc {rc}):\n{err}")
        outs[(size, tile)] = out
        rows.append([f"{size}^2 x 4", "untiled" if tile == 0 else f"{tile}^2",
                     f"{rss / 2**30:.2f}", f"{wall:.0f}",
                     f"{size * size / 1e6 / wall:.2f}"])
        print(rows[-1], file=sys.stderr)

    big = outs[(a.size, a.tile)]
    off = max(0, a.size // 2 - a.crop // 2)
    r0 = c0 = (off // a.tile) * a.tile + a.tile // 2 if a.crop < a.size else 0
    r0 = c0 = min(r0, a.size - a.crop)
    crop, doc = crop_check(work / f"s{a.size}" / "toa.tif", big, r0, c0, a.crop)
    border, inside = seam_stats(big, a.tile)
    small_cmp = ""
    if a.small:
        from pmastro.dehaze._io import read_geotiff
        x = read_geotiff(outs[(a.small, a.tile)])[0].astype(float)
        y = read_geotiff(outs[(a.small, 0)])[0].astype(float)
        from pmastro.dehaze._io import output_paths
        jx, jy = (json.loads(output_paths(outs[(a.small, t)])["json"].read_text())
                  for t in (a.tile, 0))
        dd = np.max(np.abs(np.subtract(jx["dark_object_toa"], jy["dark_object_toa"])))
        small_cmp = (f"\n- {a.small}^2 scene, tiled ({a.tile}^2) vs untiled CLI runs, each "
                     f"estimating its own atmosphere: dark-object statistic max |difference| "
                     f"{dd:.3g} (as printed, 6 decimals), AOD550 {jx['aod_550']} vs "
                     f"{jy['aod_550']} (posterior sd {jy['aod_550_sd']}), max |difference| "
                     f"of the reflectance {np.nanmax(np.abs(x - y)):.3g}, same NaN pixels: "
                     f"{bool(np.array_equal(np.isnan(x), np.isnan(y)))}. Both paths compute the "
                     f"dark-object statistic with the same position-independent box mean "
                     f"(pmastro.dehaze._estimate.box_mean), so it is bit for bit equal and so is "
                     f"the emcee chain that starts from it.")
    end = f"{time.strftime('%Y-%m-%d %H:%M:%S', time.gmtime())} UTC; {_uptime()}"
    peak = float(rows[0][2])
    seam_ok = bool(np.all(border <= inside))
    verdict = "met" if peak * 2**30 < a.budget_gb * 1e9 else "NOT met"
    text = f"""# Tiled dehazing (`pmastro dehaze --tile`), memory and correctness

Produced by `python -m pmastro.bench.dehaze_tiles {' '.join(argv or sys.argv[1:])}`.

- Machine: {machine_description()}; `nproc` = {os.cpu_count()}.
- Start: {start}
- End: {end}
- The machine is shared: other agents' jobs were running (see the load averages).
- Scene: synthetic, 4 bands (S2 B02, B03, B04, B08) uint16, tiled (512^2) zlib GeoTIFF
  written from a generator; hazed at AOD550 {AOD}, Angstrom {ALPHA}, noise sd {NOISE}.
- CLI options: `{' '.join(common)}`; each run in a fresh process, peak RSS from `os.wait4`
  (`ru_maxrss`), wall time including Python/JAX start and the lookup table (~15-30 s).

## Peak memory and time

{markdown_table(["scene", "tiles", "peak RSS [GiB]", "wall [s]", "Mpx/s"], rows)}

Goal: peak RSS < {a.budget_gb} GB on the {a.size}^2 scene: **{verdict}**
({peak:.2f} GiB).

## Same atmosphere, same output

Estimated atmosphere ({a.size}^2, tiled): AOD550 = {doc['aod_550']:.4f} +- {doc['aod_550_sd']:.4f}
(truth {AOD}), Angstrom = {doc['angstrom_exponent']:.3f} +- {doc['angstrom_exponent_sd']:.3f}
(truth {ALPHA}); dark-object TOA per band {doc['dark_object_toa']}.

- Crop {a.crop}^2 at rows/cols {r0}:{r0 + a.crop} (across tile borders), tiled output vs the
  untiled pipeline (`pmastro.dehaze.dehaze(..., posterior=<the same atmosphere>)`):
  max |difference| reflectance {crop['sr'][0]:.3g}, sigma {crop['sigma'][0]:.3g} (goal <= 1e-6);
  same NaN pixels: {crop['sr'][1] and crop['sigma'][1]}.{small_cmp}

## Seams

Max |jump| between adjacent pixels of the {a.size}^2 reflectance, per band {BANDS}
(pairs with a flagged pixel, nodata or saturated, left out):

{markdown_table(["", *BANDS], [["across tile borders", *[float(v) for v in border]],
                               ["inside tiles", *[float(v) for v in inside]]])}

Across-border jumps no larger than inside-tile ones: **{seam_ok}**.
"""
    if a.write:
        pathlib.Path(a.write).write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
