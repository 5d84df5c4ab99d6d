"""Benchmark of pmastro.dehaze (``pmastro bench dehaze [--parts ...]``).

Parts (``--parts lut,real,speed,synthetic``; all by default), printed as Markdown (and appended
to ``--write FILE``):

- ``lut``: lookup table vs direct plane-parallel solves (max error over random points inside
  the table, evaluation speed), nstr convergence of the terms, and the centre-wavelength
  approximation against solar-weighted band integration.
- ``real``: the `_a` Belgium scenes against iCOR (per-band RMSE, bias, PSNR, SSIM over valid,
  non-cloud pixels: reference R, G, B < 0.3) for ours, dark-object subtraction and the dark
  channel prior; the two USGS scenes from their MTL; before/after PNGs into ``--png-dir``.
  ``--eval`` adds the evaluation-only `_b` halves (run once, for the final table). The PNGs
  are at half resolution (every second pixel), TOA left, surface right, same stretch.
- ``speed``: megapixels per second on a synthetic 2048^2 4-band image.
- ``synthetic``: procedural land-cover scenes hazed by the forward model; recovered surface
  RMSE, AOD error and coverage of the 68 % / 95 % intervals.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import sys
import tempfile
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from scipy import ndimage  # noqa: E402

from pmastro.bench._util import machine_description, markdown_table  # noqa: E402
from pmastro.dehaze import (  # noqa: E402
    band_integrated_terms,
    build_lut,
    dark_channel_prior,
    dark_object_subtraction,
    dehaze,
    direct_terms,
    forward,
    invert,
    invert_with_uncertainty,
    load_sensor,
)
from pmastro.dehaze._io import read_scene  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parents[2]
SAT = ROOT.parent / "shared" / "data" / "satellite"


# ----------------------------------------------------------------------------- metrics

def ssim_masked(x, y, mask, data_range=1.0, sigma=1.5):
    """Mean SSIM (Wang et al. 2004, Gaussian window sigma 1.5, K1 0.01, K2 0.03) over mask;
    pixels outside the mask are set to the masked mean of y in both images before filtering."""
    fill = float(np.mean(y[mask]))
    x = np.where(mask, x, fill)
    y = np.where(mask, y, fill)
    g = lambda a: ndimage.gaussian_filter(a, sigma, truncate=3.5)
    c1, c2 = (0.01 * data_range) ** 2, (0.03 * data_range) ** 2
    mx, my = g(x), g(y)
    sxx, syy, sxy = g(x * x) - mx * mx, g(y * y) - my * my, g(x * y) - mx * my
    s = ((2 * mx * my + c1) * (2 * sxy + c2)) / ((mx * mx + my * my + c1) * (sxx + syy + c2))
    return float(np.mean(s[mask]))


def metrics(est, ref, mask):
    d = est[mask] - ref[mask]
    rmse = float(np.sqrt(np.mean(d * d)))
    return dict(rmse=rmse, bias=float(d.mean()), psnr=float(20 * np.log10(1.0 / rmse)),
                ssim=ssim_masked(est, ref, mask))


# ----------------------------------------------------------------------------- lut

def part_lut(out):
    s2 = load_sensor("sentinel2_msi")
    bands = s2.select(["B02", "B03", "B04", "B08"])
    t0 = time.perf_counter()
    lut = build_lut(bands, nstr=8)
    t_build = time.perf_counter() - t0
    rng = np.random.default_rng(7)
    n = 24
    pts = np.column_stack([rng.uniform(0.02, 1.0, n), rng.uniform(0.0, 2.5, n),
                           rng.uniform(0, 75, n), rng.uniform(0, 55, n),
                           rng.uniform(0, 180, n)])
    errs = {k: [] for k in ("path", "t_down", "t_up", "s", "toa@0.2")}
    t_direct = 0.0
    for a, al, sz, vz, ra in pts:
        t1 = time.perf_counter()
        d = direct_terms(bands, aod_550=a, angstrom_exponent=al, sun_zenith_deg=sz,
                         view_zenith_deg=vz, relative_azimuth_deg=ra, nstr=8)
        t_direct += time.perf_counter() - t1
        tt = lut.terms(a, al, sz, vz, ra)
        for k in ("path", "t_down", "t_up", "s"):
            errs[k].append(np.max(np.abs(np.asarray(getattr(tt, k)) - getattr(d, k))))
        toa = lambda t: np.asarray(t.path) + np.asarray(t.t) * 0.2 / (1 - np.asarray(t.s) * 0.2)
        errs["toa@0.2"].append(np.max(np.abs(toa(tt) - toa(d))))
    f = jax.jit(lambda th: lut.terms(th[0], th[1], th[2], th[3], th[4]))
    g = jax.jit(jax.grad(lambda th: jnp.sum(lut.terms(th[0], th[1], th[2], th[3], th[4]).path)))
    th = jnp.asarray(pts[0])
    jax.block_until_ready(f(th))
    jax.block_until_ready(g(th))
    t1 = time.perf_counter()
    for i in range(200):
        jax.block_until_ready(f(th + 1e-6 * i))
    t_eval = (time.perf_counter() - t1) / 200
    t1 = time.perf_counter()
    for i in range(200):
        jax.block_until_ready(g(th + 1e-6 * i))
    t_grad = (time.perf_counter() - t1) / 200
    rows = [[k, f"{max(v):.2e}", f"{np.median(v):.2e}"] for k, v in errs.items()]
    out.append("## Lookup table vs direct solves\n")
    out.append(f"S2 B02/B03/B04/B08, continental, 1013.25 hPa, nstr 8; default grid (band AOD "
               f"0-3, 31 nodes uniform in sqrt(AOD), sun zenith 0-80 step 8, view zenith 0-60 "
               f"step 10, relative azimuth 0-180 step 15); {n} random points (AOD550 0.02-1, "
               f"alpha 0-2.5, sun zenith 0-75, view zenith 0-55, any azimuth), max over the 4 "
               f"bands.\n")
    out.append(markdown_table(["term", "max abs error", "median abs error"], rows))
    out.append(f"\nBuild: {t_build:.1f} s (1364 solves, incl. compilation). Evaluation of all "
               f"4 bands' terms (jit): {t_eval * 1e6:.0f} us; its gradient w.r.t. (AOD, alpha, "
               f"geometry): {t_grad * 1e6:.0f} us; a direct solve of the 4 bands: "
               f"{t_direct / n * 1e3:.0f} ms (speed-up {t_direct / n / t_eval:.0f}x).\n")

    # nstr convergence at the S2 scene geometry
    geo = dict(sun_zenith_deg=44.0, view_zenith_deg=6.07, relative_azimuth_deg=133.8)
    ref = direct_terms(bands, aod_550=0.2, angstrom_exponent=1.3, nstr=32, **geo)
    rows = []
    for ns in (8, 16):
        d = direct_terms(bands, aod_550=0.2, angstrom_exponent=1.3, nstr=ns, **geo)
        rows.append([ns] + [f"{np.max(np.abs(getattr(d, k) - getattr(ref, k))):.1e}"
                            for k in ("path", "t_down", "t_up", "s")])
    out.append("### nstr convergence (vs nstr 32; S2 scene geometry, AOD 0.2, alpha 1.3)\n")
    out.append(markdown_table(["nstr", "path", "T_down", "T_up", "S"], rows))

    # band integration vs centre wavelength
    rows = []
    l8 = load_sensor("landsat8_oli")
    for sen, names in ((s2, ["B02", "B03", "B04", "B08"]), (l8, ["B2", "B3", "B4"])):
        bb = sen.select(names)
        kw = dict(aod_550=0.2, angstrom_exponent=1.3, nstr=8, **geo)
        c = direct_terms(bb, **kw)
        bi = band_integrated_terms(bb, n_wavelengths=5, **kw)
        for i, b in enumerate(bb):
            dr = []
            for rho in (0.05, 0.3):
                toa = bi.path[i] + bi.t_down[i] * bi.t_up[i] * rho / (1 - bi.s[i] * rho)
                y = toa - c.path[i]
                dr.append(y / (c.t_down[i] * c.t_up[i] + c.s[i] * y) - rho)
            rows.append([f"{sen.name} {b.name}", f"{c.path[i]:.5f}", f"{bi.path[i]:.5f}",
                         f"{bi.path[i] - c.path[i]:+.1e}",
                         f"{(c.t_down[i] * c.t_up[i]) - (bi.t_down[i] * bi.t_up[i]):+.1e}",
                         f"{dr[0]:+.1e}", f"{dr[1]:+.1e}"])
    out.append("\n### Centre wavelength vs band integration (box response, solar-weighted, 5 "
               "wavelengths; AOD 0.2, alpha 1.3, S2 geometry)\n")
    out.append(markdown_table(["band", "path (centre)", "path (band)", "path diff",
                               "T diff", "rho_s error at 0.05", "rho_s error at 0.3"], rows))
    bb = s2.select(["B02", "B03", "B04", "B08"])
    lut5 = build_lut(bb, sun_zenith_deg=44.0, view_zenith_deg=6.07, relative_azimuth_deg=133.8,
                     n_wavelengths=5)
    rows = []
    for al in (0.3, 1.3, 2.3):
        d = band_integrated_terms(bb, aod_550=0.3, angstrom_exponent=al, nstr=8, **geo)
        t = lut5.terms(0.3, al, 44.0, 6.07, 133.8)
        rows.append([al] + [f"{np.max(np.abs(np.asarray(getattr(t, k)) - getattr(d, k))):.1e}"
                            for k in ("path", "t_down", "t_up", "s")])
    out.append("\nThe CLI's default table (`--band-integration 5`: the same solar-weighted rule, "
               "aerosol depth across the band with alpha_ref = 1.3) against direct band "
               "integration at the true alpha (S2 B02-B08, AOD 0.3; max over bands):\n")
    out.append(markdown_table(["alpha", "path", "T_down", "T_up", "S"], rows))


# ----------------------------------------------------------------------------- real data

def _read_ref(path, nbands):
    import tifffile
    r = tifffile.imread(path).astype(float)
    bad = r >= 65000  # nodata 65535 and the saturated values near 65 000 over clouds
    r = r / 1e4
    r[bad] = np.nan
    return r[:nbands]


def _ours(path, workdir, extra=()):
    from pmastro.dehaze.cli import main
    o = pathlib.Path(workdir) / (pathlib.Path(path).parent.name + ".tif")
    t0 = time.perf_counter()
    rc = main([str(path), "-o", str(o), "--quiet", *extra])
    dt = time.perf_counter() - t0
    if rc != 0:
        raise RuntimeError(f"pmastro dehaze failed on {path}")
    import tifffile
    return (tifffile.imread(o).astype(float), json.loads(
        pathlib.Path(str(o.with_suffix("")) + "_atmosphere.json").read_text()), dt,
        tifffile.imread(str(o.with_suffix("")) + "_sigma.tif").astype(float))


def part_real(out, png_dir, evaluate=False):
    from pmastro.dehaze._io import preview_rgb
    scenes = ["s2_mol_belgium_20190411_a", "l8_mol_belgium_20200613_a"]
    if evaluate:
        scenes += ["s2_mol_belgium_20190411_b", "l8_mol_belgium_20200613_b"]
    rows = []
    atm_rows = []
    with tempfile.TemporaryDirectory() as wd:
        for name in scenes:
            d = SAT / name
            if not d.is_dir():
                out.append(f"\n{name}: not found under {SAT}; skipped.\n")
                continue
            sc = read_scene(d / "toa.tif")
            meta = json.loads((d / "meta.json").read_text())
            ref_bands = meta["sr_bands"]
            ref = _read_ref(d / "icor_sr.tif", len(ref_bands))
            idx = [sc.band_names.index(b) for b in ref_bands]
            toa = sc.toa[idx]
            sr, atm, dt, sig = _ours(d / "toa.tif", wd)
            sr = sr[idx]
            sig = sig[idx]
            dos = dark_object_subtraction(toa)
            rgb = [ref_bands.index(b) for b in ("B04", "B03", "B02")]
            dcp = np.full_like(toa, np.nan)
            dcp[rgb] = dark_channel_prior(toa[rgb])
            mask = (np.all(np.isfinite(ref), 0) & np.all(np.isfinite(toa), 0)
                    & np.all(ref[rgb] < 0.3, 0))
            for method, arr in (("raw TOA", toa), ("dark-object subtraction", dos),
                                ("dark channel prior", dcp), ("pmastro.dehaze", sr)):
                for i, b in enumerate(ref_bands):
                    if method == "dark channel prior" and i not in rgb:
                        continue
                    m = metrics(arr[i], ref[i], mask)
                    rows.append([name, method, b, f"{m['rmse']:.4f}", f"{m['bias']:+.4f}",
                                 f"{m['psnr']:.1f}", f"{m['ssim']:.3f}"])
            for i, b in enumerate(ref_bands):
                err = sr[i][mask] - ref[i][mask]
                s = sig[i][mask]
                atm_rows.append([name, b, f"{np.median(s):.4f}",
                                 f"{np.mean(np.abs(err) < s):.2f}",
                                 f"{np.mean(np.abs(err) < 2 * s):.2f}"])
            out.append(f"\n{name}: AOD550 {atm['aod_550']:.3f} +- {atm['aod_550_sd']:.3f} "
                       f"(95 % {atm['aod_550_interval_95']}), Angstrom "
                       f"{atm['angstrom_exponent']:.2f} +- {atm['angstrom_exponent_sd']:.2f}; "
                       f"{int(mask.sum())} pixels compared; CLI wall time {dt:.1f} s. iCOR's "
                       f"AOT raster: 14 (raw integer, probably AOT550 0.14).")
            if png_dir is not None:
                preview_rgb(toa[:, ::2, ::2], sr[:, ::2, ::2], rgb,
                            pathlib.Path(png_dir) / f"dehaze_{name}.png")
        out.append("\n## Real data against iCOR (valid, non-cloud pixels: iCOR R, G, B < 0.3)\n")
        out.append(markdown_table(["scene", "method", "band", "RMSE", "bias", "PSNR dB",
                                   "SSIM"], rows))
        out.append("\nPSNR = 20 log10(1 / RMSE) (data range 1); SSIM with data range 1, "
                   "Gaussian window sigma 1.5, averaged over the compared pixels.\n")
        out.append("### Our 1-sigma against the error relative to iCOR (not a truth: iCOR has "
                   "its own errors)\n")
        out.append(markdown_table(["scene", "band", "median sigma", "abs(err) < sigma",
                                   "abs(err) < 2 sigma"], atm_rows))

        rows = []
        for name, f in (("l8_LC80200392015216LGN00_crop512", "l1t_dn.tif"),
                        ("l8_LC80460282016177LGN00_150m_crop512", "l1t_dn.tif")):
            p = SAT / name / f
            if not p.is_file():
                continue
            sr, atm, dt, _ = _ours(p, wd)
            sc = read_scene(p)
            bands = load_sensor("landsat8_oli").select(sc.band_names)
            rgbi = [next(i for i, b in enumerate(bands) if b.name == n)
                    for n in ("B4", "B3", "B2")]
            if png_dir is not None:
                preview_rgb(sc.toa[:, ::2, ::2], sr[:, ::2, ::2], rgbi,
                            pathlib.Path(png_dir) / f"dehaze_{name}.png")
            med = lambda a, i: float(np.nanmedian(a[i]))
            rows.append([name, f"{90 - atm['geometry_deg']['sun_zenith']:.2f}",
                         f"{atm['aod_550']:.3f} +- {atm['aod_550_sd']:.3f}",
                         f"{atm['angstrom_exponent']:.2f} +- {atm['angstrom_exponent_sd']:.2f}",
                         f"{med(sc.toa, rgbi[2]):.3f} -> {med(sr, rgbi[2]):.3f}",
                         f"{dt:.1f}"])
        out.append("\n## USGS Landsat-8 scenes from their MTL (no reference)\n")
        out.append(markdown_table(["scene", "sun elevation (MTL)", "AOD550", "Angstrom",
                                   "median blue TOA -> surface", "CLI s"], rows))


# ----------------------------------------------------------------------------- speed

def part_speed(out):
    rng = np.random.default_rng(0)
    n = 2048
    bands = load_sensor("sentinel2_msi").select(["B02", "B03", "B04", "B08"])
    geo = (40.0, 5.0, 120.0)
    lut = build_lut(bands, sun_zenith_deg=geo[0], view_zenith_deg=geo[1],
                    relative_azimuth_deg=geo[2])
    rho = _procedural_scene(rng, n, bands)
    terms = lut.terms(0.3, 1.3, *geo)
    toa = np.asarray(forward(jnp.asarray(rho), terms)) + rng.normal(size=rho.shape) * 0.002
    toa32 = jnp.asarray(toa.astype(np.float32))
    mp = n * n / 1e6

    def best(fn, k=3):
        fn()
        ts = []
        for _ in range(k):
            t0 = time.perf_counter()
            fn()
            ts.append(time.perf_counter() - t0)
        return min(ts)

    t_inv = best(lambda: jax.block_until_ready(invert(toa32, terms)))
    cov = np.zeros((4, 3, 3))
    t_unc = best(lambda: jax.block_until_ready(
        invert_with_uncertainty(toa32, terms, noise_sd=0.002, terms_cov=cov)))
    t_est = best(lambda: dehaze(toa, bands, geo, lut=lut), k=1)
    from pmastro.dehaze import estimate_atmosphere
    t_est_only = best(lambda: estimate_atmosphere(toa, lut, bands, geo), k=1)
    from pmastro.dehaze import dark_statistics
    t_dark = best(lambda: dark_statistics(toa, noise_sd=0.002), k=1)
    t0 = time.perf_counter()
    build_lut(bands, sun_zenith_deg=41.0, view_zenith_deg=5.0, relative_azimuth_deg=120.0)
    t_lut = time.perf_counter() - t0
    t_dos = best(lambda: dark_object_subtraction(toa), k=1)
    rgb = toa[[2, 1, 0]]
    t_dcp = best(lambda: dark_channel_prior(rgb), k=1)
    rows = [["inversion rho_s only (jit, float32, in memory)", f"{t_inv:.3f}",
             f"{mp / t_inv:.1f}"],
            ["inversion + 1-sigma (noise + atmosphere covariance)", f"{t_unc:.3f}",
             f"{mp / t_unc:.1f}"],
            ["estimation only (dark statistics, optimistix MAP, grid posterior)",
             f"{t_est_only:.3f}", f"{mp / t_est_only:.2f}"],
            ["  of which dark statistics (3x3 box mean, percentiles; the O(pixels) part)",
             f"{t_dark:.3f}", f"{mp / t_dark:.2f}"],
            ["estimation + inversion with sigma (tiles of 256 rows, NumPy copies)",
             f"{t_est:.3f}", f"{mp / t_est:.2f}"],
            ["lookup table for one scene geometry (4 bands x 31 AOD, warm jit)",
             f"{t_lut:.2f}", "-"],
            ["dark-object subtraction (NumPy, 4 bands)", f"{t_dos:.3f}", f"{mp / t_dos:.1f}"],
            ["dark channel prior (NumPy/SciPy, 3 bands)", f"{t_dcp:.2f}", f"{mp / t_dcp:.2f}"]]
    out.append(f"\n## Speed on a synthetic {n}x{n} 4-band image (float64 input; best of 3, "
               f"estimation once after a warm-up)\n")
    out.append(markdown_table(["step", "seconds", "megapixels/s"], rows))


# ----------------------------------------------------------------------------- synthetic

CLASSES = {  # indicative surface reflectance at blue, green, red, NIR
    "water": (0.03, 0.04, 0.02, 0.01),
    "forest": (0.02, 0.04, 0.02, 0.30),
    "crop": (0.04, 0.08, 0.05, 0.40),
    "grass": (0.05, 0.09, 0.07, 0.30),
    "soil": (0.08, 0.12, 0.16, 0.25),
    "urban": (0.10, 0.11, 0.12, 0.18),
}


def _field(rng, n, scale):
    f = ndimage.gaussian_filter(rng.normal(size=(n, n)), scale, mode="wrap")
    return (f - f.mean()) / f.std()


def _procedural_scene(rng, n, bands):
    """Land-cover mosaic (classes of CLASSES by thresholding a smooth random field, spectra
    jittered per scene, multiplicative texture) plus a dark class (about 8 % of the pixels)
    whose per-band reflectance is drawn from the dark-object prior of the sensor file. The
    other classes are kept at least 0.005 above it: the prior is on the *darkest* objects'
    reflectance, and a synthetic scene that obeys the model's assumption tests its inference
    (calibration); a scene that breaks it tests robustness (not done here)."""
    names = list(CLASSES)
    lab = np.digitize(_field(rng, n, n / 24), np.linspace(-1.6, 1.6, len(names) - 1))
    spec = np.array([CLASSES[k] for k in names]) * rng.uniform(0.8, 1.2, (len(names), 4))
    rho = np.moveaxis(spec[lab], -1, 0)
    rho = rho * (1 + 0.08 * np.stack([_field(rng, n, 2.0) for _ in range(4)]))
    dark_mask = _field(rng, n, n / 40) > 1.4
    dm = np.array([b.dark_rho_mean for b in bands])
    ds = np.array([b.dark_rho_sd for b in bands])
    dark = np.maximum(dm + ds * rng.normal(size=4), 0.002)
    rho = np.maximum(rho, dark[:, None, None] + 0.005)
    rho[:, dark_mask] = dark[:, None] * (1 + 0.02 * rng.normal(size=(4, int(dark_mask.sum()))))
    return np.clip(rho, 0.001, 0.9)


def _binom_line(name, k, n, p0):
    """'k/n = f (nominal p0, binomial sd s; z)' for a coverage count."""
    f = k / n
    sd = np.sqrt(p0 * (1 - p0) / n)
    return [name, f"{k}/{n} = {100 * f:.1f} % (nominal {100 * p0:.0f} %, binomial sd "
                  f"{100 * sd:.1f} points, z = {(f - p0) / sd:+.2f})"]


def part_synthetic(out, trials, size, noise=0.002, seed=2026, json_path=None):
    bands = load_sensor("sentinel2_msi").select(["B02", "B03", "B04", "B08"])
    rng = np.random.default_rng(seed)
    res = []
    t0 = time.perf_counter()
    for k in range(trials):
        aod = rng.uniform(0.05, 1.0)
        alpha = float(np.clip(rng.normal(1.3, 0.5), -0.4, 2.9))
        geo = (rng.uniform(20, 60), rng.uniform(0, 10), rng.uniform(0, 180))
        rho = _procedural_scene(rng, size, bands)
        lut = build_lut(bands, sun_zenith_deg=geo[0], view_zenith_deg=geo[1],
                        relative_azimuth_deg=geo[2])
        toa = np.asarray(forward(jnp.asarray(rho), lut.terms(aod, alpha, *geo)))
        toa = toa + noise * rng.normal(size=toa.shape)
        sr, sd, post, _ = dehaze(toa, bands, geo, lut=lut, noise_sd=noise, seed=k)
        err = sr - rho
        z = np.abs(err) / sd
        res.append(dict(aod=aod, alpha=alpha, aod_hat=post.aod_550, aod_sd=post.aod_550_sd,
                        in68=post.aod_interval_68[0] <= aod <= post.aod_interval_68[1],
                        in95=post.aod_interval_95[0] <= aod <= post.aod_interval_95[1],
                        a_in68=post.angstrom_interval_68[0] <= alpha
                        <= post.angstrom_interval_68[1],
                        a_in95=post.angstrom_interval_95[0] <= alpha
                        <= post.angstrom_interval_95[1],
                        rmse=np.sqrt(np.mean(err**2, axis=(1, 2))),
                        pix68=float(np.mean(z < 1.0)), pix95=float(np.mean(z < 1.96))))
        print(f"trial {k}: AOD {aod:.3f} -> {post.aod_550:.3f} +- {post.aod_550_sd:.3f}, "
              f"RMSE {np.round(res[-1]['rmse'], 4)}, in68 {res[-1]['in68']} in95 "
              f"{res[-1]['in95']} alpha in68 {res[-1]['a_in68']} in95 {res[-1]['a_in95']}",
              file=sys.stderr, flush=True)
    dt = time.perf_counter() - t0
    rm = np.array([r["rmse"] for r in res])
    aerr = np.array([r["aod_hat"] - r["aod"] for r in res])
    out.append(f"\n## Synthetic truth (seed {seed}): {trials} trials, {size}x{size}, S2 "
               f"B02/B03/B04/B08, "
               f"noise {noise} (1-sigma TOA reflectance), AOD ~ U(0.05, 1), alpha ~ N(1.3, "
               f"0.5), sun zenith U(20, 60), view zenith U(0, 10), relative azimuth U(0, 180); "
               f"{dt:.0f} s in all\n")
    n = len(res)
    cnt = lambda key: int(sum(bool(r[key]) for r in res))
    rows = [["surface RMSE per band over all pixels of all trials",
             " / ".join(f"{x:.4f}" for x in np.sqrt(np.mean(rm**2, 0)))],
            ["surface RMSE per band, mean over trials", " / ".join(f"{x:.4f}"
                                                                   for x in rm.mean(0))],
            ["surface RMSE per band, worst trial", " / ".join(f"{x:.4f}" for x in rm.max(0))],
            ["trials with every band's RMSE <= 0.01", f"{np.mean(np.all(rm <= 0.01, 1)):.2f}"],
            ["AOD error: mean / RMS / max abs", f"{aerr.mean():+.4f} / "
             f"{np.sqrt(np.mean(aerr**2)):.4f} / {np.abs(aerr).max():.4f}"],
            ["AOD posterior sd, median", f"{np.median([r['aod_sd'] for r in res]):.4f}"],
            _binom_line("AOD truth inside its 68 % interval", cnt("in68"), n, 0.68),
            _binom_line("AOD truth inside its 95 % interval", cnt("in95"), n, 0.95),
            _binom_line("alpha truth inside its 68 % interval", cnt("a_in68"), n, 0.68),
            _binom_line("alpha truth inside its 95 % interval", cnt("a_in95"), n, 0.95),
            ["pixels with abs(error) < 1 sigma / < 1.96 sigma (mean over trials)",
             f"{np.mean([r['pix68'] for r in res]):.3f} / "
             f"{np.mean([r['pix95'] for r in res]):.3f}"]]
    out.append(markdown_table(["quantity", "value"], rows))
    if json_path:
        with open(json_path, "w") as f:
            json.dump([{k: (v.tolist() if isinstance(v, np.ndarray) else
                            bool(v) if isinstance(v, (bool, np.bool_)) else float(v))
                        for k, v in r.items()} for r in res], f, indent=1)
    return res


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="pmastro bench dehaze")
    p.add_argument("--parts", default="lut,real,speed,synthetic")
    p.add_argument("--trials", type=int, default=50)
    p.add_argument("--size", type=int, default=512)
    p.add_argument("--seed", type=int, default=2026, help="synthetic study seed")
    p.add_argument("--json", help="synthetic study: write every trial's numbers here")
    p.add_argument("--eval", action="store_true", help="also the evaluation-only _b halves")
    p.add_argument("--png-dir", default=str(ROOT / "benchmarks"))
    p.add_argument("--write", help="append the Markdown to this file")
    a = p.parse_args(argv)
    out = [f"\n# `pmastro bench dehaze {' '.join(argv)}`\n", f"Machine: {machine_description()}"
           f", {os.getloadavg()[0]:.2f} 1-min load at start\n"]
    parts = a.parts.split(",")
    unknown = set(parts) - {"lut", "real", "speed", "synthetic"}
    if unknown:
        print(f"pmastro bench dehaze: unknown part(s) {sorted(unknown)}", file=sys.stderr)
        return 2
    if "lut" in parts:
        part_lut(out)
    if "real" in parts:
        part_real(out, a.png_dir, a.eval)
    if "speed" in parts:
        part_speed(out)
    if "synthetic" in parts:
        part_synthetic(out, a.trials, a.size, seed=a.seed, json_path=a.json)
    out.append(f"\nLoad average at the end: {os.getloadavg()}\n")
    text = "\n".join(out)
    print(text)
    if a.write:
        with open(a.write, "a") as f:
            f.write(text + "\n")
    return 0
