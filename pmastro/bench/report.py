"""``pmastro bench report``: every method on the shared scenes, error against time, and the
``method = "auto"`` chooser checked against the same references.

Scenes (32 x 32 images of the Mitsuba camera unless said; a 32 x 32 pixel of the 30-degree
camera is exactly the 4 x 4 box average of a 128 x 128 reference's pixels, so the shared
references are compared after 4 x 4 binning):

- ``homog-single``: the Mitsuba homogeneous cube (sigma_t 2, albedo 0.8, isotropic, star at the
  centre), single scattering. Reference: our closed-form single scattering (equiangular, 1536
  nodes, 40 x 40 sub-pixel rays), checked against the independent 1-D quadrature
  ``analytic_homog_single.npy`` (shared/reference/mitsuba).
- ``homog-multi``: same cube, all orders. Reference: homog-single's reference for the single
  scattering plus orders >= 2 by path tracing with next-event estimation along the flights
  (``PathTracer(nee="segment", min_order=2)``, 16384 spp; its noise is removed in quadrature
  and printed), cross-checked with Mitsuba's ``ref_homog_multi`` and the former reference (all
  orders by the vertex form, 4096 spp, noise 0.12: near a star inside the medium its 1/r^2 at
  the vertices has infinite variance).
- ``shell-single``: nebula-shell (HG g = 0.6) single scattering. Reference: our converged
  deterministic image, checked against Mitsuba's ``ref_shell_single``.
- ``shell-iso-multi``: nebula-shell with isotropic scattering, all orders. Reference: path
  tracing, 4096 spp (tests/data/render/shell_iso_multi_32.npz).
- ``slab``: DISORT case c_hg_g0.75_ssa0.9_tau1_mu0_0.5 (plane-parallel, HG 0.75, tau 1),
  the 18 top-of-atmosphere radiances. Reference: DISORT (pydisort, nstr 128).
- ``sky``: the noon sky dome (models/atmospheres/noon.toml at 450, 550, 650 nm), single
  scattering, 32 x 32 fisheye. Reference: our deterministic single scattering at 1280
  adaptive nodes and 40 Gauss-Legendre shadow nodes, 18 x 18 sub-pixel rays.
  (The deterministic references' node and ray counts are off the ladders of ``pmastro.auto``:
  a choice on a reference's own nodes would share its quadrature error and look exact.)

Transmittance rows: the camera rays' transmittance (pixel-centre rays) by ray marching and by
delta, ratio and residual ratio tracking, against closed forms or a 16384-step march.

Times are wall seconds of a compiled call (a warm-up call first), on this machine, with the
load average printed; errors are relative L2 against the reference named in each table.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax
import numpy as np

ROOT = Path(__file__).resolve().parents[2]
SHARED = ROOT.parent / "shared"
DATA = ROOT / "tests" / "data"
BOX = [[-1.0] * 3, [1.0] * 3]
N = 32


def _bin(a, f):
    h, w = a.shape[:2]
    return a.reshape(h // f, f, w // f, f, *a.shape[2:]).mean(axis=(1, 3))


def rel_l2(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


def _timed(fn, warm=True, short=0.05, reps=7):
    """(output, seconds) of one call; a call shorter than ``short`` seconds is repeated
    ``reps`` times and the median taken (millisecond calls vary by 2x from call to call)."""
    if warm:
        fn()
    t0 = time.perf_counter()
    out = fn()
    t = time.perf_counter() - t0
    if t < short:
        ts = []
        for _ in range(reps):
            t0 = time.perf_counter()
            fn()
            ts.append(time.perf_counter() - t0)
        t = float(np.median(ts))
    return out, t


def mitsuba_camera(n=N):
    from ..camera import Perspective

    return Perspective([0, 0, 4.0], [0, 0, 0.0], [0, 1, 0], 30.0, n, n)


def homog_scene():
    from .. import media, phase
    from ..lights import PointLight
    from ..scene import Scene

    return Scene(media.Homogeneous(2.0, 0.8, phase.Isotropic(), bounds=BOX),
                 PointLight([0, 0, 0.0], 10.0))


def shell_scene(g=0.6):
    from .. import media, phase
    from ..lights import PointLight
    from ..scene import Scene

    dens = np.load(ROOT / "models/nebulae/shell_density.npy")
    ph = phase.Isotropic() if g == 0 else phase.HenyeyGreenstein(g)
    return Scene(media.Grid(dens, BOX, sigma_t=8.0, albedo=0.8, phase=ph),
                 PointLight([0, 0, 0.0], 10.0))


def sky_job(n=N):
    import tomllib

    from ..spec import parse

    path = ROOT / "models/atmospheres/noon.toml"
    doc = tomllib.loads(path.read_text())
    wl = doc["scene"]["wavelengths_nm"]
    text = path.read_text().replace(f"width = {doc['camera']['width']}", f"width = {n}").replace(
        f"height = {doc['camera']['height']}", f"height = {n}").replace(
        f"wavelengths_nm = {wl}", "wavelengths_nm = [450.0, 550.0, 650.0]")
    return parse(text, path=str(path), base=path.parent)


# ---------------------------------------------------------------------------------------------
# references


def _cached(name, fn):
    """References that take minutes are kept in benchmarks/refs/ (delete to recompute)."""
    p = ROOT / "benchmarks" / "refs" / f"{name}.npz"
    if p.exists():
        with np.load(p) as z:
            return {k: z[k] for k in z.files}
    out = fn()
    p.parent.mkdir(parents=True, exist_ok=True)
    np.savez(p, **out)
    return out


def _homog_single_reference(cam):
    """Closed-form single scattering, 1536 equiangular nodes; 40 x 40 sub-pixel rays graded
    toward the star's image (a 1/r singularity), and 160 x 160 in the 4 x 4 pixels about it,
    where even graded rules converge slowest (counts off auto's ladders: module docstring)."""
    import jax.numpy as jnp

    from ..integrators import SingleScattering
    from ..render import focus_of, pixel_radiance, render

    scene = homog_scene()
    integ = SingleScattering(1536, sampling="equiangular")
    img = render(scene, cam, integ, spp=40 * 40, focus="lights")
    fc = focus_of(scene, cam)
    r0, c0 = int(round(fc[1])) - 2, int(round(fc[0])) - 2
    rr, cc = (x.ravel() for x in np.meshgrid(np.arange(r0, r0 + 4), np.arange(c0, c0 + 4),
                                             indexing="ij"))
    f = jax.jit(lambda r, c: pixel_radiance(scene, cam, integ, None, r, c, jax.random.key(0),
                                            160 * 160, jnp.asarray(fc)))
    for r, c in zip(rr, cc, strict=True):
        img[r, c] = np.asarray(f(r, c))
    return {"mean": img}


def _split_reference(scene, cam, single, spp, passes, seed):
    """Orders >= 2 by path tracing along flights, added to a single-scattering image
    ``single``: the pixels next to a star, where the single scattering's 1/b makes every Monte
    Carlo estimate heavy-tailed, come from the deterministic image, and the orders above from
    an estimator whose weight near the star is ~1/r, not the vertices' 1/r^2 (``PathTracer``,
    ``nee``)."""
    from ..integrators import PathTracer
    from ..render import render

    integ = PathTracer(64, nee="segment", min_order=2)
    a = np.stack([render(scene, cam, integ, spp=spp, key=jax.random.key(seed + p))
                  for p in range(passes)]).astype(np.float64)
    return {"mean": single + a.mean(0), "stderr": a.std(0, ddof=1) / np.sqrt(passes),
            "multiple": a.mean(0), "spp": np.array(spp * passes)}


BOUND = "its own error, estimated (first order in the sub-pixel rays per side)"


def _vs_previous(name, img, n_old, n_new):
    """For a reference off auto's ladders (module docstring): the difference D from the
    earlier, on-ladder reference kept in benchmarks/refs/ (n_old x n_old sub-pixel rays, now
    n_new x n_new) gives the new one's error, D n_old / (n_new - n_old),
    if it falls only as 1/n (pixels cut by an edge, e.g. the fisheye's rim: the conservative
    case). A tolerance below it cannot be checked against this reference."""
    p = ROOT / "benchmarks" / "refs" / f"{name}.npz"
    if not p.exists():
        return {}
    with np.load(p) as z:
        d = rel_l2(z["mean"], img)
    return {"vs the previous on-ladder reference": d, BOUND: d * n_old / (n_new - n_old)}


def ref_uncertainty(ref):
    """What a reference cannot resolve: its Monte Carlo noise or its estimated own error."""
    return max(ref[2], ref[3].get(BOUND, 0.0))


def references():
    from ..integrators import SingleScattering
    from ..render import render
    from ..transmittance import GaussLegendre, RayMarching

    refs = {}
    cam = mitsuba_camera()
    mit = SHARED / "reference" / "mitsuba"
    # homog-single
    r = _cached("homog_single_32_v2", lambda: _homog_single_reference(cam))
    checks = _vs_previous("homog_single_32", r["mean"], 32, 40)
    if (mit / "analytic_homog_single.npy").exists():
        checks["vs analytic_homog_single (4x4 binned; its 3x3 sub-pixel rays per 128-pixel)"] = \
            rel_l2(_bin(np.load(mit / "analytic_homog_single.npy"), 4), r["mean"][..., 0])
    refs["homog-single"] = (r["mean"], "closed-form single scattering, equiangular nodes; "
                            "sub-pixel rays graded toward the star (160^2 near it, 40^2 "
                            "elsewhere)", 0.0, checks)
    # homog-multi
    single = r["mean"]
    r = _cached("homog_multi_32_split", lambda: _split_reference(homog_scene(), cam, single,
                                                                 256, 64, 7100))
    noise = float(np.linalg.norm(r["stderr"]) / np.linalg.norm(r["mean"]))
    checks = {}
    if (mit / "ref_homog_multi.npy").exists():
        checks["vs Mitsuba ref_homog_multi (binned; its noise 16 %/4)"] = rel_l2(
            _bin(np.load(mit / "ref_homog_multi.npy"), 4), r["mean"][..., 0])
    old = ROOT / "benchmarks" / "refs" / "homog_multi_32.npz"
    if old.exists():
        with np.load(old) as z:
            checks["vs the former reference (vertex NEE, 4096 spp, its noise 0.12)"] = rel_l2(
                z["mean"], r["mean"])
    refs["homog-multi"] = (r["mean"], f"homog-single's reference + orders >= 2 by path tracing "
                           f"with NEE along flights, {int(r['spp'])} spp", noise, checks)
    # shell-single
    r = _cached("shell_single_32_v2", lambda: {"mean": render(
        shell_scene(0.6), cam, SingleScattering(1536, light_cache=224, shadow=RayMarching(256)),
        spp=20 * 20)})
    checks = _vs_previous("shell_single_32", r["mean"], 8, 20)
    if (mit / "ref_shell_single.npy").exists():
        b = _bin(np.load(mit / "ref_shell_single.npy"), 4)
        se = np.sqrt(_bin(np.load(mit / "ref_shell_single_stderr.npy") ** 2, 4) / 16)
        checks["vs Mitsuba ref_shell_single (binned)"] = rel_l2(r["mean"][..., 0], b)
        checks["Mitsuba binned noise"] = float(np.linalg.norm(se) / np.linalg.norm(b))
    refs["shell-single"] = (r["mean"], "deterministic single scattering, 1536 nodes, 224^3 "
                            "light cache, 20 x 20 sub-pixel rays", 0.0, checks)
    # shell-iso-multi
    p = DATA / "render" / "shell_iso_multi_32.npz"
    with np.load(p) as z:
        m, se, spp = z["mean"], z["stderr"], int(z["passes"]) * int(z["spp_per_pass"])
    refs["shell-iso-multi"] = (m[..., None], f"path tracing, {spp} spp (tests/data/render)",
                               float(np.linalg.norm(se) / np.linalg.norm(m)), {})
    # sky
    job = sky_job()
    # (rim pixels by the sub-pixel rule moved onto the image circle, camera.clip_offsets,
    # since 2026-12-19; the earlier references sky_single_32_cov6 / _v3, made with the mean
    # over the rays inside, first order at the rim, were removed)
    _cached("sky_single_32_clip12", lambda: {"mean": render(
        job.scene, job.camera, SingleScattering(1024, sampling="adaptive",
                                                shadow=GaussLegendre(32)), spp=144,
        pixel_batch=4)})  # for the own-error estimate of the next
    r = _cached("sky_single_32_clip18", lambda: {"mean": render(
        job.scene, job.camera, SingleScattering(1280, sampling="adaptive",
                                                shadow=GaussLegendre(40)), spp=18 * 18,
        pixel_batch=2)})  # memory: 1280 x 40 shadow nodes per ray
    refs["sky"] = (r["mean"], "deterministic single scattering, 1280 adaptive nodes, 40 "
                   "Gauss-Legendre shadow nodes, 18 x 18 sub-pixel rays", 0.0,
                   _vs_previous("sky_single_32_clip12", r["mean"], 12, 18))
    return refs


# ---------------------------------------------------------------------------------------------
# methods


def _image_methods(name, quick):
    """(family, label, integrator, spp) rows for an image scene."""
    from ..integrators import PathTracer, SingleScattering, SingleScatteringMC
    from ..transmittance import GaussLegendre

    rows = []
    single = name in ("homog-single", "shell-single", "sky")
    if single:
        if name == "homog-single":
            mk = [(s, spp, lambda s: SingleScattering(s, sampling="equiangular"))
                  for s, spp in ((8, 1), (16, 4), (32, 16), (64, 64), (128, 256))]
        elif name == "shell-single":
            mk = [(s, spp, lambda s, lc=lc: SingleScattering(s, light_cache=lc))
                  for s, spp, lc in ((16, 1, 32), (32, 4, 48), (64, 16, 64), (128, 16, 96),
                                     (256, 64, 128))]
        else:
            mk = [(s, spp, lambda s, g=g: SingleScattering(s, sampling="adaptive",
                                                           shadow=GaussLegendre(g)))
                  for s, spp, g in ((16, 1, 8), (32, 1, 12), (64, 4, 16), (128, 16, 24),
                                    (256, 16, 32))]
        for s, spp, f in mk[: 3 if quick else None]:
            rows.append(("single scattering (deterministic)", f"{s} nodes, {spp} spp", f(s), spp))
        for spp in (4, 16, 64)[: 2 if quick else None]:
            rows.append(("single scattering (Monte Carlo)", f"{spp} spp", SingleScatteringMC(),
                         spp))
            rows.append(("path tracing (1 bounce)", f"{spp} spp", PathTracer(1), spp))
        return rows
    for spp in (16, 64, 256)[: 2 if quick else None]:
        rows.append(("path tracing", f"{spp} spp", PathTracer(64), spp))
    if name == "homog-multi":  # the star inside the medium (in nebula-shell: a cavity)
        for spp in (16, 64, 256)[: 2 if quick else None]:
            rows.append(("path tracing (NEE along flights)", f"{spp} spp",
                         PathTracer(64, nee="segment"), spp))
    try:
        from ..integrators._radiosity import VolumetricRadiosity
    except ImportError:
        VolumetricRadiosity = None
    if VolumetricRadiosity is not None and name in ("homog-multi", "shell-iso-multi"):
        for c, s, spp in ((8, 32, 1), (16, 64, 4), (24, 128, 16), (32, 256, 16))[
                : 2 if quick else None]:
            rows.append(("radiosity", f"{c}^3 cells, {s} nodes, {spp} spp",
                         VolumetricRadiosity(cells=c, num_steps=s), spp))
    try:
        from ..integrators import _photon
    except ImportError:
        _photon = None
    if _photon is not None and name in ("homog-multi", "shell-iso-multi"):
        rows += _photon_rows(_photon, quick)
    return rows


def _photon_rows(mod, quick):
    """Photon counts x4 per row; the beam radius shrinks as n^(-1/4) from 0.08 at 8192 and k-NN
    grows k with a search cap 1.5 (k/n)^(1/3) (the settings of pmastro.bench.photon)."""
    rows = []
    for i, n in enumerate((2**13, 2**15, 2**17)[: 2 if quick else None]):
        k = (16, 32, 48)[i]
        rows.append(("photon map k-NN", f"{n} photons, k={k}",
                     mod.PhotonMapKNN(n_photons=n, k=k, max_radius=1.5 * (k / n) ** (1 / 3)), 1))
        r = 0.08 * (n / 2**13) ** -0.25
        rows.append(("photon beam estimate", f"{n} photons, r={r:.3g}",
                     mod.PhotonMapBeam(n_photons=n, radius=r), 1))
    return rows


def run_image_scene(name, ref, quick, noise=0.0, cache=None):
    """Rows of every fixed method on one scene; rows already in ``cache`` (a dict keyed by
    (scene, method, settings), from ``--rows-cache``) are reused, new ones appended to it."""

    scene, cam = _scene_camera(name)
    out = []
    for fam, label, integ, spp in _image_methods(name, quick):
        if cache is not None:
            hit = [r for k, r in cache.items() if k[:2] == (name, fam) and
                   k[2].split(" (")[0] == label]
            if hit:
                out.append(hit[0])
                continue
        try:
            fn = _fixed_image_call(scene, cam, integ, spp)
            img, t_first = _timed(fn, warm=False)
            if t_first < 60:
                img, t = _timed(fn, warm=False)
                note = ""
            else:
                t, note = t_first, " (incl. compile)"
        except (TypeError, ValueError) as e:
            out.append([name, fam, label, "n/a", "n/a", "n/a", f"not applicable: {e}"[:120]])
            continue
        except Exception as e:  # noqa: BLE001 - a failing row is reported, not fatal
            out.append([name, fam, label, "n/a", "n/a", "n/a",
                        f"failed: {type(e).__name__}: {e}"[:160]])
            print(out[-1], flush=True)
            continue
        e = rel_l2(img, ref)
        out.append([name, fam, label + note, t, e, float(np.sqrt(max(e**2 - noise**2, 0.0))),
                    ""])
        print(out[-1], flush=True)
        if cache is not None:
            cache.add(out[-1])
    return out


def _scene_camera(name):
    if name.startswith("homog"):
        return homog_scene(), mitsuba_camera()
    if name == "shell-single":
        return shell_scene(0.6), mitsuba_camera()
    if name == "shell-iso-multi":
        return shell_scene(0.0), mitsuba_camera()
    job = sky_job()
    return job.scene, job.camera


def transmittance_rows(quick):
    """T of the camera rays (pixel centres; valid ones: on the fisheye, inside its circle) by
    every transmittance estimator."""
    import jax.numpy as jnp

    from ..transmittance import (
        DeltaTracking,
        Exact,
        RatioTracking,
        RayMarching,
        ResidualRatioTracking,
    )

    rows = []
    for name in ("homog-single", "shell-single", "sky"):
        scene, cam = _scene_camera(name)
        m = scene.medium
        rr, cc = (x.ravel() for x in np.meshgrid(np.arange(cam.height), np.arange(cam.width),
                                                 indexing="ij"))
        o, d, ok = jax.vmap(lambda r, c, cam=cam: cam.pixel_ray(r, c, 0.5, 0.5))(
            jnp.asarray(rr), jnp.asarray(cc))
        ok = np.broadcast_to(np.asarray(ok), rr.shape)
        o, d = o[ok], d[ok]
        ref_est = Exact() if m.has_exact_optical_depth else RayMarching(16384)
        tmax = 1e30 if scene.surface is None else 2e5
        T = lambda est, spp, o=o, d=d, m=m, tmax=tmax: jax.jit(jax.vmap(  # noqa: E731
            lambda oo, dd, k: jax.vmap(lambda kk: est(m, oo, dd, tmax, kk).T)(
                jax.random.split(k, spp)).mean(0)))(o, d, jax.random.split(jax.random.key(3),
                                                                            o.shape[0]))
        ref = np.asarray(T(ref_est, 1))
        label = "closed form" if m.has_exact_optical_depth else "16384-step march"
        ests = [("ray marching", f"{s} steps", RayMarching(s), 1) for s in (16, 64, 256)]
        for spp in (4, 64):
            ests += [("delta tracking", f"{spp} samples", DeltaTracking(), spp),
                     ("ratio tracking", f"{spp} samples", RatioTracking(), spp),
                     ("residual ratio tracking", f"{spp} samples", ResidualRatioTracking(), spp)]
        for fam, lab, est, spp in ests:
            f = lambda est=est, spp=spp, T=T: np.asarray(T(est, spp))  # noqa: E731
            val, t = _timed(f)
            e = rel_l2(val, ref)
            rows.append([name + " (camera-ray T)", fam, lab, t, e, e, label])
    return rows


def slab_rows(quick):
    from ..integrators import PathTracer
    from ..planeparallel._cli import parse_case

    case = _slab_case()
    ref = np.asarray(case["outputs"]["toa_up_I"])
    lay, kw = parse_case(case, 0)
    rows = []
    for n in (4, 8, 16, 32):
        val, t = _timed(_fixed_slab_call(lay, kw, n))
        e = rel_l2(val, ref)
        rows.append(["slab", "plane-parallel (discrete ordinates)", f"nstr {n}", t, e, e,
                     "DISORT nstr 128"])
    scene, dirs = slab_scene(case)
    for spp in (1024, 4096, 16384)[: 2 if quick else None]:
        f = lambda spp=spp: slab_pt(scene, dirs, spp, PathTracer(200))  # noqa: E731
        val, t = _timed(f)
        e = rel_l2(val.reshape(ref.shape), ref)
        rows.append(["slab", "path tracing", f"{spp} paths per direction", t, e, e,
                     "DISORT nstr 128"])
    return rows


def _slab_case():
    cases = json.loads((DATA / "disort" / "cases.json").read_text())
    return next(c for c in cases if c["id"] == "c_hg_g0.75_ssa0.9_tau1_mu0_0.5")


def slab_scene(case):
    from .. import media, phase
    from ..lights import DirectionalLight
    from ..scene import Scene

    inp = case["inputs"]
    layer = inp["layers"][0]
    g = layer["components"][0]["g"]
    mu0 = inp["mu0"]
    slab = media.Homogeneous(layer["dtau"], layer["ssa"], phase.HenyeyGreenstein(g),
                             bounds=[[-1e4, -1e4, 0.0], [1e4, 1e4, 1.0]])
    scene = Scene(slab, DirectionalLight([np.sqrt(1 - mu0**2), 0.0, mu0], inp["fbeam"]))
    dirs = []
    for dphi in inp["view_dphi_deg"]:
        for mu in inp["view_mu"]:
            s = np.sqrt(1 - mu**2)
            # camera ray = minus the upwelling direction; DISORT's dphi = 0 is the forward
            # half plane: cos(scattering angle) = -mu mu0 + s s0 cos(dphi) with the sun on +x
            dirs.append([s * np.cos(np.radians(dphi)), s * np.sin(np.radians(dphi)), -mu])
    return scene, np.asarray(dirs)


def slab_pt(scene, dirs, spp, integ):
    import jax.numpy as jnp

    o = jnp.array([0.0, 0.0, 2.0])

    def one(d, k):
        ks = jax.random.split(k, spp)
        return jax.vmap(lambda kk: integ.radiance(scene, o, d, kk, None))(ks)[:, 0]

    f = jax.jit(jax.vmap(one))
    return np.asarray(f(jnp.asarray(dirs), jax.random.split(jax.random.key(5), len(dirs)))
                      ).mean(1)


# ---------------------------------------------------------------------------------------------
# method = "auto"

IMAGE_SCENES = ("homog-single", "homog-multi", "shell-single", "shell-iso-multi", "sky")
MAX_AUTO_S = 60.0  # auto may not choose a render predicted to take longer
ORDERS = {"homog-single": 1, "shell-single": 1, "sky": 1, "homog-multi": "all",
          "shell-iso-multi": "all"}


def auto_rows(refs, tolerances, scenes=IMAGE_SCENES, fixed=()):
    """``fixed``: the fixed-method rows; on all-orders scenes a tolerance that no fixed method
    of the table reaches is not attempted (the report says so): every all-orders candidate's
    pilot climbs its ladders with a global prepare per rung, minutes each on this machine."""
    from .. import auto
    from ..render import render

    out = []
    for name in scenes:
        scene, cam = _scene_camera(name)
        ref, _, noise, _ = refs[name]
        unresolved = ref_uncertainty(refs[name])
        for tol in tolerances:
            best = min((x[5] for x in fixed if x[0] == name and isinstance(x[5], float)),
                       default=None)
            if ORDERS[name] == "all" and best is not None and max(best, noise) > tol:
                out.append([name, tol, "not run", f"no fixed method reaches it (best "
                            f"{best:.2g}; reference noise {noise:.2g})", "-", "-", "-", "-"])
                continue
            retime = _best_fixed_timer(name, tol, fixed, unresolved, scene, cam)
            t_fixed = [retime()] if retime else []
            t0 = time.perf_counter()
            try:
                ch = auto.choose(scene, cam, tol, orders=ORDERS[name], max_seconds=MAX_AUTO_S)
            except Exception as e:  # noqa: BLE001 - ToleranceError or a failure: reported
                out.append([name, tol, "none", f"{type(e).__name__}: {e}"[:200], "-", "-",
                            "-", time.perf_counter() - t0])
                print(out[-1], flush=True)
                continue
            wall_choose = time.perf_counter() - t0
            fn = lambda ch=ch, scene=scene, cam=cam: render(  # noqa: E731
                scene, cam, ch.integrator, spp=ch.spp, key=jax.random.key(2), focus="lights",
                focus_spp=ch.settings.get("focus_spp"), prepared=ch.prepared)
            img, t_render = _timed(fn, warm=t_choose_ok(ch))
            err = rel_l2(img, ref)
            err_c = float(np.sqrt(max(err**2 - noise**2, 0.0)))
            if unresolved > tol:  # the reference cannot tell whether the tolerance is met
                err_c = (f"{err_c:.2g} (unverifiable: reference noise or own error "
                         f"{unresolved:.2g} > tolerance)")
            if retime:
                t_fixed.append(retime())
            out.append([name, tol, ch.method, ", ".join(f"{k}={v}" for k, v in
                                                       ch.settings.items()),
                        ch.predicted_error, err_c, ch.pilot_seconds + t_render,
                        wall_choose + t_render, t_fixed])
            print(out[-1], flush=True)
    case = _slab_case()
    from ..planeparallel._cli import parse_case

    lay, kw = parse_case(case, 0)
    refv = np.asarray(case["outputs"]["toa_up_I"])
    for tol in tolerances:
        t0 = time.perf_counter()
        sol, ch = auto.choose_planeparallel(lay, tol, **kw)
        wall = time.perf_counter() - t0
        n = ch.settings["nstr"]
        retime = _best_fixed_timer("slab", tol, fixed, 0.0)
        t_fixed = [retime()] if retime else []
        # the whole choice, compiled (the returned solution is its last solve: no render)
        t = _timed(lambda tol=tol: auto.choose_planeparallel(lay, tol, **kw))[1]
        if retime:
            t_fixed.append(retime())
        out.append(["slab", tol, ch.method, f"nstr={n}", ch.predicted_error,
                    rel_l2(np.asarray(sol.toa_up_I), refv), t, wall, t_fixed])
    return out


def _fixed_image_call(scene, cam, integ, spp):
    """The call a fixed image row times (the table and the re-timing beside auto)."""
    from ..render import render

    return lambda: render(scene, cam, integ, spp=spp, key=jax.random.key(1))


def _fixed_slab_call(lay, kw, n):
    """The call a fixed plane-parallel row times."""
    from ..planeparallel import solve

    return lambda: np.asarray(solve(lay, nstr=n, **kw).toa_up_I)


def _best_fixed_row(fixed, name, tol, unresolved):
    """The fastest fixed row of ``name`` meeting ``tol``, or None (also when the reference's
    noise or own error, ``unresolved``, exceeds ``tol``: it cannot tell)."""
    ok = [x for x in fixed if x[0] == name and isinstance(x[3], float)
          and isinstance(x[5], float) and x[5] <= tol and unresolved <= tol]
    return min(ok, key=lambda x: x[3]) if ok else None


def _best_fixed_timer(name, tol, fixed, unresolved, scene=None, cam=None):
    """A function timing, now, the fastest fixed row of the table meeting ``tol`` (as that
    table times it: a compiled call, the median of 7 if short; the row is its ``row``), or
    None if none meets it.
    The report times auto beside it, before and after, and divides by their mean: the
    machine's speed moves by up to 2-3x between the fixed rows' part of the run and auto's
    (the previous report: the sky's 32-node row 0.029, 0.0105, 0.0114 s in three runs)."""
    best = _best_fixed_row(fixed, name, tol, unresolved)
    if best is None:
        return None
    label = best[2].split(" (")[0]
    if name == "slab":
        from ..planeparallel._cli import parse_case

        if not label.startswith("nstr "):
            return None
        fn = _fixed_slab_call(*parse_case(_slab_case(), 0), int(label.split()[1]))
    else:
        hit = [(integ, spp) for fam, lab, integ, spp in _image_methods(name, False)
               if fam == best[1] and lab == label]
        if not hit:
            return None
        fn = _fixed_image_call(scene, cam, *hit[0])
    timer = lambda: _timed(fn)[1]  # noqa: E731
    timer.row = best
    return timer


def t_choose_ok(ch):
    """Warm the final render up first (so its time excludes compilation) unless it is long."""
    return ch.predicted_seconds < 60


# ---------------------------------------------------------------------------------------------


def _plots(rows, auto, path_prefix):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scenes = []
    for r in rows:
        if r[0] not in scenes:
            scenes.append(r[0])
    paths = []
    ncol = 3
    nrow = -(-len(scenes) // ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(5 * ncol, 4 * nrow), squeeze=False)
    for ax, sc in zip(axes.ravel(), scenes, strict=False):
        fams = {}
        for r in rows:
            if r[0] == sc and isinstance(r[3], float) and r[5] > 0:
                fams.setdefault(r[1], []).append((r[3], r[5]))
        for fam, pts in fams.items():
            pts.sort()
            ax.loglog(*zip(*pts, strict=True), "o-", label=fam, ms=4)
        for a in auto:
            if a[0] == sc and isinstance(a[5], float) and a[5] > 0:
                ax.loglog(a[6], a[5], "k*", ms=10)
                ax.axhline(a[1], color="0.8", lw=0.6, ls="--")
        ax.set_title(sc, fontsize=9)
        ax.set_xlabel("wall s")
        ax.set_ylabel("rel L2 error")
        ax.legend(fontsize=6)
    for ax in axes.ravel()[len(scenes):]:
        ax.axis("off")
    fig.tight_layout()
    p = f"{path_prefix}.png"
    fig.savefig(p, dpi=110)
    paths.append(p)
    return paths


class _RowCache(dict):
    def __init__(self, path):
        super().__init__()
        self.path = Path(path)
        if self.path.exists():
            for line in self.path.read_text().splitlines():
                r = json.loads(line)
                self[tuple(r[:3])] = r

    def add(self, r):
        self[tuple(r[:3])] = r
        with open(self.path, "a", encoding="utf-8") as fh:
            fh.write(json.dumps(r) + "\n")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="pmastro bench report", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="fewer settings per method")
    p.add_argument("--out", default=str(ROOT / "benchmarks" / "RESULTS_report.md"))
    p.add_argument("--plot", default=str(ROOT / "benchmarks" / "report_error_time"))
    p.add_argument("--scenes", default=",".join(IMAGE_SCENES + ("slab",)))
    p.add_argument("--tolerances", default="1e-1,1e-2,1e-3")
    p.add_argument("--no-auto", action="store_true")
    p.add_argument("--rows-cache", default=None,
                   help="JSON-lines file of measured fixed-method rows: reused, new rows "
                        "appended (a long report resumes where it stopped)")
    a = p.parse_args(argv)
    jax.config.update("jax_enable_x64", True)
    from ._util import machine_description, markdown_table

    machine = machine_description()
    scenes = a.scenes.split(",")
    refs = references()
    rows = []
    cache = _RowCache(a.rows_cache) if a.rows_cache else None
    for name in scenes:
        if name in IMAGE_SCENES:
            rows += run_image_scene(name, refs[name][0], a.quick, refs[name][2], cache)
    if "slab" in scenes:
        rows += slab_rows(a.quick)
    rows += transmittance_rows(a.quick)
    tols = [float(t) for t in a.tolerances.split(",")]
    auto = [] if a.no_auto else auto_rows(refs, tols, [s for s in scenes if s in IMAGE_SCENES],
                                          rows)
    noise_of = {k: ref_uncertainty(v) for k, v in refs.items()}
    for r in auto:  # best fixed method meeting the tolerance (where the reference can tell)
        best = _best_fixed_row(rows, r[0], r[1], noise_of.get(r[0], 0.0))
        beside = r.pop(8) if len(r) > 8 else []  # its times beside auto's, before and after
        t_best = float(np.mean(beside)) if beside else (best[3] if best else None)
        r += [(f"{best[1]}, {best[2]}: {best[3]:.3g} s" + (
            f"; beside auto {' / '.join(f'{x:.3g}' for x in beside)} s" if beside else ""))
              if best else "none meets it",
              f"{r[6] / t_best:.2g}" if best and isinstance(r[6], float) else "-"]
    ref_lines = []
    for name in scenes:
        if name in refs:
            _, what, noise, checks = refs[name]
            extra = "; ".join(f"{k}: {v:.3g}" for k, v in checks.items())
            ref_lines.append(f"- **{name}**: {what}; its own noise (rel L2) {noise:.2g}"
                             + (f"; {extra}" if extra else ""))
    if "slab" in scenes:
        ref_lines.append("- **slab**: DISORT (pydisort 1.8.13, cdisort), nstr 128, the 18 "
                         "TOA radiances (3 azimuths x 6 view cosines)")
    plots = _plots(rows, auto, a.plot)
    text = "\n".join([
        "## All methods: error against time, and `method = \"auto\"`", "",
        f"Machine: {machine}",
        f"Command: `pmastro bench report{' --quick' if a.quick else ''}`"
        " (from the repository root)", "",
        "Errors are relative L2 against the reference of each scene (below); where the "
        "reference is itself noisy its noise is also removed in quadrature (that column decides "
        "what meets a tolerance); a tolerance below a reference's noise or estimated own error "
        "cannot be checked against it: no fixed row counts as meeting it and auto's error there "
        "is marked unverifiable. Times are wall seconds of a compiled call (a first call "
        "compiles) unless marked.", "",
        "References:", *ref_lines, "",
        markdown_table(["scene", "method", "settings", "wall s", "rel L2",
                        "rel L2 (ref noise removed)", "note"], rows), "",
        "### `method = \"auto\"`", "",
        "Auto time = pilot run seconds (compilation excluded, as for the fixed rows) + the "
        "render with the chosen settings; the last column divides it by the time of the "
        "fastest fixed row of the table above that meets the same tolerance, timed again "
        "beside auto (just before its choice and just after its render; the mean of the two), "
        "since the machine's speed drifts between the two parts of the run. Wall = with "
        "compilation.", "",
        markdown_table(["scene", "tolerance", "chosen", "settings", "predicted error",
                        "measured error", "auto s", "auto wall s", "best fixed method meeting it",
                        "auto / best"], auto) if auto else "(not run)", "",
        *[f"![error against time]({Path(x).name})" for x in plots], ""])
    print(text)
    from ..io import atomic_write

    with atomic_write(a.out, "w") as fh:
        fh.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
