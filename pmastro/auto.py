"""Error-budgeted rendering: ``method = "auto"`` with a ``tolerance`` (relative L2 of the image).

The rule, in four steps (each measured in ``benchmarks/RESULTS_report.md``):

1. **Classify** the scene from its static facts and a cheap probe: does the medium emit,
   scatter, is it homogeneous, is its phase function isotropic, is it an atmosphere; which
   scattering orders are asked for (``orders=1``: single scattering only, ``"all"``).
   Candidate families: no scattering -> emission-absorption quadrature; single scattering (or
   multiple scattering bounded below the budget: max albedo x max optical depth < tol / 4) ->
   deterministic single scattering; all orders -> volumetric radiosity (isotropic grid or
   homogeneous media lit by point lights), photon beams, path tracing.
2. **Pilot pixels**: a preview at the cheapest settings (of at most ``PREVIEW_PER_PILOT x
   pilot_pixels`` pixels: each block's centre pixel stands for its block, and the pixels next
   to a star are rendered themselves), then ``pilot_pixels`` pixels drawn by systematic
   sampling with probability ~ 0.9 I^2 / sum I^2 + 0.1 / n_pixels, so that
   sum_j e_j^2 / (M p_j) estimates the image's squared error ||e||^2 without bias and the
   bright pixels that dominate a relative L2 are looked at.
3. **Settings** (deterministic methods): every error-controlling setting has a ladder of values
   (about 2x cost per rung). From the cheapest rungs, greedy ascent on the pilot pixels: for
   each setting, d_k = ||I - I(setting k one rung up)|| / ||I(...)||, inflated by 1 / (1 - r_k)
   (r_k the error ratio of the rung: the order p of errors ~ h^p that fits the setting's last
   two differences on its own resolution h -- 1 / nodes, 1 / rays per side -- gives
   r_k = (h_up / h)^p, clipped to [0.25, 0.75]; first order until two differences exist. On
   a doubling ladder r_k is the ratio of the differences; the sub-pixel ladder's steps are
   not constant, n = 4, 6, 8, 12, ... rays per side); stop when the settings' errors
   e_k = d_k / (1 - r_k), combined in quadrature, sqrt(sum_k e_k^2) <= ``safety x tolerance``
   (``SAFETY`` = 0.5; ``COMBINE``). Quadrature is the error of independent error fields; if
   all were aligned their sum is at most sqrt(n) times it, so with n <= 4 settings (every
   ladder here: nodes, sub-pixel rays, focus rays or shadow nodes, light cache) the tolerance
   is still met whenever each e_k is right. The sum had been the rule: on the report's
   single-scattering scenes it over-predicted the measured error by 1.2-4.7x
   (benchmarks/RESULTS_report.md), so auto refined past the cheapest settings that met the
   tolerance (nebula-shell at 1e-3: 12.8 s, error 2.9e-4, against 4.8 s and 11 s, errors
   2.5e-4 and 2.9e-4, in quadrature in two runs; benchmarks/scripts/auto_combine.py). In
   quadrature the prediction can fall below the measured error (the homogeneous cube at
   1e-2: 4.5e-3 against 5.1e-3), which the factor SAFETY covers.
   Else raise the setting with the largest squared error removed per predicted full-render second
   (prepare included: a finer light cache costs its whole volume once, whatever the pixels),
   among the per-pixel settings whose own error passes the target, if any (and the
   prepare-only ones): those must be raised anyway, and raising another per-pixel setting
   first makes them dearer, their costs multiplying.
   A setting that changes only ``prepare`` and not the cost of a pixel (the light cache) is
   rendered at the rung above the ascent's base, which the pilot has built already to measure
   d: its error is counted as that rung's, d r / (1 - r), so the pilot stops one build sooner
   (measured on nebula-shell at 0.1: the 32^3 cache was built only to be thrown away); and
   climbing it builds the rung above that one, so the climb is priced at the measured step
   times the measured growth of ``prepare`` (the light cache ~ R^4; measured on nebula-shell
   before the rule below with benchmarks/scripts/auto_trace.py: auto at 1e-2 in 0.21 s instead
   of 0.53 s, at 1e-3 in 14 s instead of 27 s; the ascent's path depends on timed costs, so
   these move from run to run: benchmarks/RESULTS_report.md).
   After a climb only the setting climbed is measured again (``REUSE``): the others keep the
   estimates of the base they were measured at, an error from one setting moving little when
   another is refined, until the estimates say the target is met; then every setting is
   measured at that base and the stop decided on those, so the stop rule is as before and the
   pilot renders fewer rungs (the ones it skips are the dearest: each costs the product of
   every setting's rung, e.g. 256 nodes x 36 rays per pixel on nebula-shell at 1e-3).
   (Setting each knob alone from a cheap start fails: errors of different settings cancel,
   e.g. footprint against quadrature error near a point light.) Monte Carlo methods: the
   per-pixel variance from independent pilot passes gives
   spp = MC_MARGIN sum var / (safety tol ||I||)^2 (MC_MARGIN = 4: heavy-tailed estimators,
   e.g. next-event estimation near a star, hide variance from a pilot).
4. **Cost**: pilot seconds per pixel (compilation excluded, timed on compiled programs; a call
   under ``PILOT_WARM`` on its second run, since the first carries milliseconds of one-time
   setup) x pixels, plus the once-per-render ``prepare`` seconds; a rung up is charged at least
   ``COST_FLOOR`` of the base's time, so that timing noise cannot make it free; the cheapest
   candidate predicted to meet the tolerance wins. A rung predicted to cost more than the best
   candidate so far (or ``max_seconds``) is not run: predicted from its ladder's last growth,
   or, where the family has a model of its ``prepare`` work (radiosity: the pairs of cells,
   which change scheme above 16^3), the base's prepare scaled by the model and its pixels by
   their last growth (``_predicted_up``). If no candidate meets it, a :class:`ToleranceError` names
   the best prediction. ``prepare`` outputs (light caches, radiosity solutions) are kept by what
   they depend on, so rungs that change only the camera-ray settings reuse them, and the chosen
   one is handed to the render (``Choice.prepared``) instead of being built again.

Nodes: in a medium with closed-form optical depth and one point light inside, equiangular
nodes (the 1/r^2 of rays passing near the star); in a grid, uniform ones, because the camera
optical depth is integrated over the same nodes and equiangular nodes leave the rim of a
nebula sparse (measured on nebula-shell: the pilot's differences between 16, 32, 64, 128
equiangular nodes were 1.1, 0.18, 0.4 -- no convergence -- where uniform nodes converge).

``render_auto`` renders with the choice and returns it (method, settings, predicted error,
pilot seconds, the candidates' predictions) for the output metadata.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .integrators import EmissionAbsorption, PathTracer, SingleScattering
from .lights import PointLight
from .render import focus_of, near_focus, pixel_radiance, render
from .transmittance import GaussLegendre, RayMarching

SAFETY = 0.5
# how the settings' predicted errors combine into the image's: "quadrature" (sqrt of the sum of
# squares, independent errors) or "linear" (their sum, the bound when all are aligned); see
# the module docstring, step 3
COMBINE = "quadrature"
REUSE = True  # during the ascent a setting not climbed keeps its estimate (module docstring)
TRACE = False  # print the greedy ascent (diagnostics)
MC_MARGIN = 4.0
COST_FLOOR = 0.1  # the least a rung up is charged, as a share of the base's time
PILOT_WARM = 0.05  # a pilot call shorter than this (s) is timed on a second run
PREVIEW_PER_PILOT = 4  # the preview renders at most ~this many times pilot_pixels


class ToleranceError(ValueError):
    """No candidate method is predicted to meet the tolerance within the limits."""


@dataclass
class Choice:
    method: str
    settings: dict
    integrator: object
    spp: int
    predicted_error: float
    predicted_seconds: float
    pilot_seconds: float
    reason: str
    candidates: list = field(default_factory=list)
    prepared: object = field(default=None, repr=False)  # the pilot's integrator.prepare output

    def metadata(self) -> dict:
        return {"auto.method": self.method,
                "auto.settings": ", ".join(f"{k}={v}" for k, v in self.settings.items()),
                "auto.predicted_rel_l2": f"{self.predicted_error:.3g}",
                "auto.predicted_seconds": f"{self.predicted_seconds:.3g}",
                "auto.pilot_seconds": f"{self.pilot_seconds:.3g}",
                "auto.reason": self.reason}


def check_tolerance(tolerance) -> float:
    if isinstance(tolerance, bool) or not isinstance(tolerance, (int, float)) or not (
            math.isfinite(tolerance) and 0.0 < tolerance < 1.0):
        raise ValueError(f"tolerance={tolerance!r} is not allowed: a relative L2 error in "
                         "(0, 1), e.g. 1e-2.")
    return float(tolerance)


def check_orders(orders):
    if isinstance(orders, bool) or orders not in (1, "all"):
        raise ValueError(f"orders={orders!r} is not allowed: 1 (single scattering) or 'all'.")
    return orders


# ---------------------------------------------------------------------------------------------
# pilot rendering of a pixel subset, compilation timed apart


class _Pilot:
    def __init__(self, scene, camera, key):
        self.scene, self.camera, self.key = scene, camera, key
        f = focus_of(scene, camera)
        self.focus = None if f is None else jnp.asarray(f, camera.origin.dtype)
        self.compile_s = 0.0
        self.run_s = 0.0
        self._prep = {}
        self._memo = {}

    def prepare(self, integrator):
        """(prepared, seconds to run prepare once, excluding compilation); kept per
        ``integrator.prepare_key()``, so rungs that change only the camera-ray settings reuse
        it."""
        k = integrator.prepare_key()
        if k not in self._prep:
            f = eqx.filter_jit(lambda i, s: i.prepare(s))
            t0 = time.perf_counter()
            jax.block_until_ready(f(integrator, self.scene))
            t1 = time.perf_counter()
            out = jax.block_until_ready(f(integrator, self.scene))
            t2 = time.perf_counter()
            self.compile_s += (t1 - t0) - (t2 - t1)
            self.run_s += t2 - t1
            self._prep[k] = (out, t2 - t1)
        return self._prep[k]

    def pixels(self, integrator, spp, rows, cols, key=None, focus_spp=None):
        """Radiance [n, n_wl] of the given pixels and the run seconds (compiled programs);
        with ``focus_spp`` the pixels next to the focus use that many rays (as ``render``)."""
        if focus_spp is not None and self.focus is not None:
            nr, nc = near_focus(np.asarray(self.focus), self.camera.height, self.camera.width)
            near = np.isin(np.asarray(rows) * self.camera.width + np.asarray(cols),
                           nr * self.camera.width + nc)
            out, t, per = None, 0.0, []
            for sel, s in ((~near, spp), (near, focus_spp)):
                if not sel.any():
                    per.append(0.0)
                    continue
                img, dt = self.pixels(integrator, s, np.asarray(rows)[sel],
                                      np.asarray(cols)[sel], key)
                if out is None:
                    out = np.zeros((len(rows),) + img.shape[1:], img.dtype)
                out[sel] = img
                t += dt
                per.append(dt / sel.sum())
            n_near = nr.size
            # predicted full-image seconds: far and near pixels at their own cost
            self.last_full_s = per[0] * (self.camera.height * self.camera.width - n_near) + \
                per[1] * n_near
            return out, t
        memo = (repr(integrator), int(spp), np.asarray(rows).tobytes(),
                np.asarray(cols).tobytes(), None if key is None else repr(key))
        if memo in self._memo:  # e.g. the near-star pixels when only the far settings change
            out, dt = self._memo[memo]
            self.last_full_s = dt * self.camera.height * self.camera.width / len(rows)
            return out, dt
        prepared, _ = self.prepare(integrator)
        key = self.key if key is None else key
        scene, camera, focus = self.scene, self.camera, self.focus

        def f(prepared, rows, cols, key):
            ks = jax.random.split(key, rows.shape[0])
            return jax.vmap(lambda r, c, k: pixel_radiance(scene, camera, integrator, prepared,
                                                           r, c, k, spp, focus))(rows, cols, ks)

        args = (prepared, jnp.asarray(rows), jnp.asarray(cols), key)
        t0 = time.perf_counter()
        comp = jax.jit(f).lower(*args).compile()
        t1 = time.perf_counter()
        out = np.asarray(jax.block_until_ready(comp(*args)))
        t2 = time.perf_counter()
        self.compile_s += t1 - t0
        dt = t2 - t1
        if dt < PILOT_WARM:
            # the first run of a compiled program carries 2-13 ms of one-time setup (the sky's
            # pilot: 11 ms, then 1.0, 0.8, 0.8 ms; benchmarks/scripts/pilot_first_run.py), which
            # made cheap rungs look dear and dear ones free: it is counted with the
            # compilation, and the program timed on a second run
            self.compile_s += dt
            t1 = time.perf_counter()
            jax.block_until_ready(comp(*args))
            dt = time.perf_counter() - t1
        self.run_s += dt
        self.last_full_s = dt * self.camera.height * self.camera.width / len(rows)
        self._memo[memo] = (out, dt)
        return out, dt


def _preview_pixels(H, W, n_max, focus=None):
    """The pixels the preview renders and how to spread them over the image: (rows, cols,
    expand), ``expand(values)`` -> (H, W, ...) values for every pixel. At most about ``n_max``
    pixels: the centre pixel of each b x b block (b = ceil(sqrt(H W / n_max)), 1 for small
    images) stands for its block, so the preview's cost does not grow with the image (a full
    preview of a 512^2 image would cost as much as a render at the cheapest settings, against
    the pilot's 64 pixels a rung); the pixels within one pixel of a star (``focus``), the
    brightest, are rendered themselves. Any positive p keeps the pilot's estimate unbiased
    (``_pilot_sample``): the preview only steers it."""
    b = max(1, math.ceil(math.sqrt(H * W / max(1, n_max))))
    br = np.minimum(np.arange(0, H, b) + b // 2, H - 1)
    bc = np.minimum(np.arange(0, W, b) + b // 2, W - 1)
    rr, cc = (x.ravel() for x in np.meshgrid(br, bc, indexing="ij"))
    n_blocks = rr.size
    if b > 1 and focus is not None:
        fr, fc = near_focus(np.asarray(focus), H, W)
    else:
        fr = fc = np.zeros(0, int)
    rows, cols = np.concatenate([rr, fr]), np.concatenate([cc, fc])

    def expand(values):
        v = np.asarray(values)
        blocks = v[:n_blocks].reshape((br.size, bc.size) + v.shape[1:])
        full = np.repeat(np.repeat(blocks, b, axis=0), b, axis=1)[:H, :W].copy()
        full[fr, fc] = v[n_blocks:]
        return full

    return rows, cols, expand


def _pilot_sample(preview, m, seed=0, offset=None):
    """Systematic sample of ``m`` pixels with p ~ 0.9 I^2/sum I^2 + 0.1/n; returns
    (rows, cols, weights) with sum_j w_j x_j estimating sum over all pixels of x (unbiased
    over the random ``offset`` in [0, 1), drawn from ``seed`` unless given)."""
    v = np.sum(np.asarray(preview, float) ** 2, axis=-1).ravel()
    n = v.size
    tot = v.sum()
    p = (0.9 * v / tot if tot > 0 else np.zeros(n)) + (0.1 if tot > 0 else 1.0) / n
    p /= p.sum()
    cdf = np.cumsum(p)
    u0 = np.random.default_rng(seed).random() if offset is None else offset
    u = (u0 + np.arange(m)) / m
    idx = np.minimum(np.searchsorted(cdf, u), n - 1)
    idx, count = np.unique(idx, return_counts=True)  # a pixel drawn twice is rendered once
    w = count / (m * p[idx])
    W = preview.shape[1]
    return idx // W, idx % W, w


def _rel_l2(a, b, w):
    num = np.sum(w * np.sum((a - b) ** 2, -1))
    den = np.sum(w * np.sum(b**2, -1))
    return float(np.sqrt(num / den)) if den > 0 else float(np.sqrt(num))


# ---------------------------------------------------------------------------------------------
# candidate families


@dataclass
class _Family:
    name: str
    dims: dict          # setting -> ladder of values (cheapest first)
    make: object        # settings dict -> (integrator, spp)
    deterministic: bool = True
    reason: str = ""
    # settings that change only ``prepare`` (built once per render, e.g. the light cache), not
    # the cost of a pixel: the finest rung the pilot built is the one rendered (see _ladder_det)
    prepare_only: tuple = ()
    # settings -> relative work of ``prepare``, where a family knows it (radiosity: the pairs
    # of cells whose factors are built); the budget rule predicts a rung's cost with it
    prepare_work: object = None


def _members(medium):
    from .media import Sum

    return medium.media if isinstance(medium, Sum) else (medium,)


def _is_atmosphere(medium):
    from .media import ExponentialAtmosphere, LayeredAtmosphere

    return any(isinstance(x, (ExponentialAtmosphere, LayeredAtmosphere))
               for x in _members(medium))


def _isotropic(medium):
    from .phase import Isotropic

    try:
        return all(isinstance(s.phase, Isotropic) for x in _members(medium)
                   for s in getattr(x, "species", ()) if s.scatters)
    except AttributeError:
        return False


def _single_point_light_inside(scene):
    pts = [li for li in scene.lights if isinstance(li, PointLight)]
    if len(pts) != 1 or len(scene.lights) != 1:
        return False
    b = np.asarray(scene.medium.bounds)
    p = np.asarray(pts[0].position)
    return bool(np.all(p >= b[0]) and np.all(p <= b[1]))


def _star_in_medium(scene):
    """A point light where the medium has positive extinction: there the path tracer's
    next-event estimate at vertices (~ 1 / r^2) has infinite variance, and it estimates along
    flights instead (``PathTracer(nee="segment")``; measured on the homogeneous cube, all
    orders at 256 spp: 0.14 relative L2 in 4.5 s against 0.37 in 1.1 s,
    benchmarks/RESULTS_report.md; orders >= 2: noise 0.15 against 0.42-0.54,
    benchmarks/scripts/pt_nee_noise.py). In a
    cavity (nebula-shell: extinction at the star below ``render.EMPTY_AT_LIGHT`` x the largest
    at 512 points of the bounds) no vertex comes near the star, and the vertex form is
    cheaper (measured there before the star's lobe was added: 3.1x the time at 1.1x the
    noise, 16 spp x 4 passes)."""
    from .render import EMPTY_AT_LIGHT, far_points

    m = scene.medium
    pts = [li for li in scene.lights if isinstance(li, PointLight)]
    far = far_points(m)
    if not pts or far is None:
        return False
    s_max = float(np.max(np.asarray(jax.vmap(m.sigma_t)(jnp.asarray(far)))))
    return any(float(np.max(np.asarray(m.sigma_t(jnp.asarray(li.position, float))))) >
               EMPTY_AT_LIGHT * s_max for li in pts)


def _families(scene, camera, orders, tol, probe):
    m = scene.medium
    steps = [8, 16, 32, 64, 128, 256, 512, 1024, 2048, 4096]
    spps = [1, 4, 16, 36, 64, 144, 256, 576, 1024, 2304, 4096]  # n x n, n even
    if m is None:
        raise ToleranceError("the scene has no medium: nothing for method='auto' to choose.")
    if not m.scatters:
        if not m.emits:
            raise ToleranceError("the medium neither emits nor scatters: the image is "
                                 "background only; use a transmittance estimator.")
        return [_Family("emission-absorption", {"steps": steps, "spp": spps},
                        lambda s: (EmissionAbsorption(s["steps"]), s["spp"]),
                        reason="no scattering: emission-absorption quadrature")]
    ms_bound = probe["albedo_max"] * probe["tau_max"]
    single = orders == 1 or ms_bound < tol / 4
    fams = []
    atmos = _is_atmosphere(m)
    if single:
        why = ("single scattering asked for" if orders == 1 else
               f"multiple scattering bounded by albedo x tau = {ms_bound:.2g} < tol/4")
        if atmos:
            gl = [4, 6, 8, 12, 16, 24, 32, 48, 64]
            fams.append(_Family("single-scattering", {"steps": steps, "shadow": gl, "spp": spps},
                                lambda s: (SingleScattering(s["steps"], sampling="adaptive",
                                                            shadow=GaussLegendre(s["shadow"])),
                                           s["spp"]), reason=why + "; atmosphere: adaptive "
                                "nodes, Gauss-Legendre shadow rays"))
        else:
            # equiangular nodes only where the camera optical depth is closed form (docstring)
            sampling = "equiangular" if (_single_point_light_inside(scene)
                                         and m.has_exact_optical_depth) else "uniform"
            dims = {"steps": steps, "spp": spps}
            if probe["focus"]:
                dims["focus_spp"] = [16, 64, 256, 1024, 4096, 16384, 65536]
            if not m.has_exact_optical_depth:
                dims["light_cache"] = [16, 24, 32, 48, 64, 96, 128, 192, 256]
            fams.append(_Family(
                "single-scattering", dims,
                lambda s, sampling=sampling: (SingleScattering(
                    s["steps"], sampling=sampling,
                    light_cache=s.get("light_cache"), shadow=RayMarching(
                        max(32, 2 * s.get("light_cache", 32)))), s["spp"]),
                reason=why + f"; {sampling} nodes",
                prepare_only=("light_cache",) if "light_cache" in dims else ()))
        return fams
    why = f"all orders (albedo x tau = {ms_bound:.2g})"
    radiosity = _radiosity_family(scene, camera)
    if radiosity is not None:
        fams.append(radiosity)
    beam = _beam_family(scene, camera)
    if beam is not None:
        fams.append(beam)
    nee = "segment" if _star_in_medium(scene) else "vertex"
    fams.append(_Family("path-tracing", {"spp": [16]},
                        lambda s: (PathTracer(64, nee=nee), s["spp"]), deterministic=False,
                        reason=why + ": unbiased Monte Carlo" + (
                            ", NEE along flights (a point light inside the medium)"
                            if nee == "segment" else "")))
    for f in fams:
        f.reason = f.reason or why
    return fams


def _beam_family(scene, camera):
    from .integrators import PhotonMapBeam

    m = scene.medium
    if m.emits or scene.surface is not None or scene.environment is not None or not (
            scene.lights) or m.bounds is None or not np.all(np.isfinite(np.asarray(m.bounds))):
        return None
    ext = float(np.max(np.asarray(m.bounds)[1] - np.asarray(m.bounds)[0]))
    # photon counts x4 per rung, the radius shrinking as n^(-1/4) from 4 % of the extent
    levels = list(range(5))
    dims = {"level": levels, "spp": [1, 4, 16, 36, 64]}
    return _Family("photon-beam", dims,
                   lambda s: (PhotonMapBeam(n_photons=2**13 * 4 ** s["level"],
                                            radius=0.04 * ext * 4.0 ** (-s["level"] / 4)),
                              s["spp"]),
                   reason="all orders: photon beams for multiple scattering + exact single "
                          "scattering")


def _radiosity_family(scene, camera):
    try:
        from .integrators._radiosity import VolumetricRadiosity
    except ImportError:
        return None
    m = scene.medium
    from .media import Grid, Homogeneous

    if not (_isotropic(m) and all(isinstance(x, (Grid, Homogeneous)) for x in _members(m))
            and all(isinstance(li, PointLight) for li in scene.lights) and scene.lights
            and not m.emits and scene.surface is None):
        return None
    # gather nodes tied to the cells (a rung each), to keep the pilot's compilations few
    dims = {"cells": [8, 12, 16, 24, 32], "spp": [1, 4, 16, 36, 64]}
    return _Family("radiosity", dims,
                   lambda s: (VolumetricRadiosity(cells=s["cells"], num_steps=8 * s["cells"]),
                              s["spp"]),
                   prepare_work=lambda s: VolumetricRadiosity(cells=s["cells"]).pair_count,
                   reason="all orders, isotropic scattering in a grid: zonal radiosity for the "
                          "multiply scattered part + exact single scattering")


# ---------------------------------------------------------------------------------------------


def _probe(scene, camera):
    """Max albedo and max camera-ray optical depth (pixel-centre rays on an 8 x 8 grid,
    64-step march)."""
    m = scene.medium
    H, W = camera.height, camera.width
    rr = np.linspace(0, H - 1, min(8, H)).round().astype(int)
    cc = np.linspace(0, W - 1, min(8, W)).round().astype(int)
    r, c = (x.ravel() for x in np.meshgrid(rr, cc, indexing="ij"))
    est = RayMarching(64)

    def tau(r, c):
        o, d, _ = camera.pixel_ray(r, c, 0.5, 0.5)
        return jnp.max(est.optical_depth(m, o, d, 1e30)[0])

    taus = np.asarray(jax.jit(jax.vmap(tau))(jnp.asarray(r), jnp.asarray(c)))
    alb = 0.0
    if m.scatters:
        b = np.asarray(m.bounds) if m.bounds is not None else None
        pts = np.random.default_rng(0).random((256, 3))
        if b is not None and np.all(np.isfinite(b)):
            pts = b[0] + pts * (b[1] - b[0])
            st = np.asarray(jax.vmap(m.sigma_t)(jnp.asarray(pts, camera.origin.dtype)))
            ss = np.asarray(jax.vmap(m.sigma_s)(jnp.asarray(pts, camera.origin.dtype)))
            ok = st > 0
            alb = float(np.max(np.where(ok, ss / np.where(ok, st, 1.0), 0.0))) if ok.any() else 0.0
        else:
            alb = 1.0
    return {"tau_max": float(np.max(taus)) if taus.size else 0.0, "albedo_max": alb,
            "focus": focus_of(scene, camera) is not None}


def _scale(setting, values):
    """A ladder's resolution h per rung, on which its error is taken to fall as h^p: 1 / the
    rays per side for sub-pixel counts (n x n ladders), 1 / the count for nodes, shadow
    nodes, light-cache and radiosity cells; 2^-rung otherwise (photon levels)."""
    v = np.asarray(values, float)
    if setting in ("spp", "focus_spp"):
        return 1.0 / np.sqrt(v)
    if setting in ("steps", "shadow", "light_cache", "cells"):
        return 1.0 / v
    return 2.0 ** -np.arange(v.size)


P_FIRST = 1.0  # the order assumed while a ladder has one difference (first order)


def _rung_ratio(h, i, d, d_prev):
    """The error ratio e(i + 1) / e(i) of rung i of a ladder with resolutions h, from its
    difference d = ||I_i - I_{i+1}|| and the one below, d_prev (None: P_FIRST), for errors
    ~ h^p: d / d_prev = x1^p (1 - x2^p) / (1 - x1^p), x1 = h_i / h_{i-1}, x2 = h_{i+1} / h_i,
    solved for p by bisection in [0.1, 16]; the ratio x2^p. On a ladder of constant step
    x1 = x2 this is d / d_prev itself; on the n x n sub-pixel ladder (n = 4, 6, 8, 12, ...) the
    plain ratio of differences would be x1^p (1 - x2^p) / (1 - x1^p), e.g. 0.35 for second
    order from n = 4 -> 6 -> 8 where the errors fall by 0.56, and the error of rung i, d /
    (1 - ratio), 1.5x too small."""
    x2 = h[i + 1] / h[i]
    if d_prev is None:
        return float(x2**P_FIRST)
    x1 = h[i] / h[i - 1]
    q = d / max(d_prev, 1e-300)

    def qp(p):
        return x1**p * (1 - x2**p) / (1 - x1**p)

    lo, hi = 0.1, 16.0  # q falls with p
    if q >= qp(lo):
        return float(x2**lo)
    if q <= qp(hi):
        return float(x2**hi)
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if qp(mid) > q else (lo, mid)
    return float(x2 ** (0.5 * (lo + hi)))


_POWER = {"quadrature": 2, "linear": 1}


def _combine(errors):
    """The image's predicted error from its settings' (``COMBINE``)."""
    if COMBINE == "linear":
        return float(sum(errors))
    return float(math.sqrt(sum(e * e for e in errors)))


def _ladder_det(pilot, fam, tol, rows, cols, w, budget=float("inf")):
    """Greedy ascent over the settings' ladders on the pilot pixels; returns (settings,
    predicted error, predicted seconds), or (None, error estimate, inf) when every ladder is
    at its top first (a ladder at its top counts with its last difference extrapolated,
    d r / (1 - r)) or the predicted time passes ``budget`` (the ascent only gets dearer). Times are
    predicted full-render seconds (prepare + every pixel), so a setting that refines the light
    cache is charged its whole volume, not a per-pixel cost. Settings in ``fam.prepare_only``
    are returned one rung above the base (the rung the pilot built to measure their d)."""
    target = SAFETY * tol
    lad = fam.dims
    scale = {k: _scale(k, v) for k, v in lad.items()}
    cache = {}
    prep_s = {}  # per rung: its prepare seconds

    def run(levels):
        """(pilot image, predicted full-render seconds: prepare + every pixel)."""
        key = tuple(levels[k] for k in lad)
        if key not in cache:
            st = {k: v[levels[k]] for k, v in lad.items()}
            integ, spp = fam.make(st)
            img, _ = pilot.pixels(integ, spp, rows, cols, focus_spp=st.get("focus_spp"))
            prep_s[key] = pilot.prepare(integ)[1]
            cache[key] = (img, prep_s[key] + pilot.last_full_s)
        return cache[key]

    levels = dict.fromkeys(lad, 0)
    last = dict.fromkeys(lad)  # per ladder: its last difference and convergence ratio
    last_r = dict.fromkeys(lad, 0.5)
    growth = {}  # per ladder: t_up / t_base of its last measured rung
    pix_growth = {}  # per ladder: the same for the pixels' part alone (prepare excluded)
    kept, stale = {}, set()  # REUSE: estimates measured at an earlier base
    while True:
        base, t_base = run(levels)
        if t_base > budget:
            return None, float("inf"), float("inf")
        est = {}
        for k, v in lad.items():
            if k in stale:
                est[k] = kept[k]
                continue
            # a rung predicted (``_predicted_up``) to cost more than the budget is not
            # run: it could not be chosen, and the base's error from this ladder is then its
            # last difference extrapolated, as at a ladder's top (nebula-shell, all orders:
            # the photon-beam pilot ran 131k photons, 7 s, only to find them over the 8 s
            # radiosity had been predicted)
            top = levels[k] + 1 >= len(v)
            if top or _predicted_up(fam, lad, levels, k, t_base, prep_s, growth,
                                    pix_growth) > budget:
                # a ladder's top: its error extrapolated from the last difference, d r / (1 - r)
                if last[k] is not None:
                    est[k] = (0.0, last[k] * last_r[k] / (1.0 - last_r[k]), float("inf"),
                              last_r[k])
                continue
            up = dict(levels)
            up[k] += 1
            img, t_up = run(up)
            growth[k] = t_up / max(t_base, 1e-12)
            p_b, p_u = (prep_s[tuple(x[q] for q in lad)] for x in (levels, up))
            pix_growth[k] = (t_up - p_u) / max(t_base - p_b, 1e-12)
            d = _rel_l2(base, img, w)
            r = float(np.clip(_rung_ratio(scale[k], levels[k], d, last[k]), 0.25, 0.75))
            # a prepare-only setting is rendered at the rung above (built already, same cost
            # per pixel): its error is that rung's, d r / (1 - r), not the base's, d / (1 - r)
            e = d * r / (1.0 - r) if k in fam.prepare_only else d / (1.0 - r)
            # a rung costs at least COST_FLOOR of the base: a rung timed as free (its
            # difference <= 0, timing noise) was climbed on any gain, however small, making
            # every later rung dearer (the sky's shadow nodes raised to 32, where the next rung
            # changed the image by 1e-14)
            dt = t_up - t_base
            if k in fam.prepare_only:
                # rendered one rung above the base, so climbing builds the rung above *that*:
                # the measured step's cost grown by the measured growth of ``prepare`` (a light
                # cache marched corner by corner grows ~ R^4: 64 -> 96 -> 128 took 1.0-1.1,
                # 5.4, 18-23 s on nebula-shell before a star's cache came from one bundle of
                # rays, ~R^3, benchmarks/scripts/light_cache_cost.py; priced at the step below,
                # the ascent had climbed to 128 for 3e-4 and spent 18 of its 25 s there)
                dt *= max(p_u / max(p_b, 1e-9), 1.0)
            est[k] = (d, e, max(dt, COST_FLOOR * t_base), r)
        total = _combine([e[1] for e in est.values()])
        if len(est) < len(lad):  # a one-rung ladder: its error is unknown
            return None, total, float("inf")
        if total <= target:
            if stale:  # the stop is decided on estimates all measured at this base
                stale = set()
                continue
            break
        if all(math.isinf(e[2]) for e in est.values()):  # every ladder at its top
            return None, total, float("inf")
        # the rung that removes the most predicted error per predicted full-render second
        # (a ladder at its top cannot be climbed: on a tie at zero gain it was picked and ran off
        # its end)
        can = [q for q in est if not math.isinf(est[q][2])]
        # a per-pixel ladder whose own error passes the target must be climbed whatever the
        # others do, and an optional per-pixel climb first makes it dearer (their costs
        # multiply, e.g. nodes x sub-pixel rays: the sky at 1e-2 went to 64 nodes before 4 rays
        # per pixel, where 16 nodes met it): while one exists, the other per-pixel ladders
        # wait. A prepare-only climb costs the same whenever it is made, so it stays a choice
        must = [q for q in can if est[q][1] > target and q not in fam.prepare_only]
        pick = must + [q for q in can if q in fam.prepare_only] if must else can
        k = max(pick, key=lambda q: est[q][1] ** _POWER[COMBINE] / est[q][2])
        if TRACE:
            print(f"auto: {fam.name} {dict((q, lad[q][levels[q]]) for q in lad)} "
                  f"{t_base:.3g} s; " + ", ".join(f"{q}: {e[1]:.2g} (+{e[2]:.2g} s)"
                                                  for q, e in est.items()) + f" -> {k}")
        last[k], last_r[k] = est[k][0], est[k][3]
        levels[k] += 1
        if REUSE:  # the settings not climbed keep their estimates (see the module docstring)
            kept, stale = est, {q for q in est if q != k}
    for k in fam.prepare_only:  # the rung above, if the pilot built it (not over the budget)
        up = dict(levels)
        up[k] += 1
        if tuple(up[q] for q in lad) in cache:
            levels = up
    chosen = {k: v[levels[k]] for k, v in lad.items()}
    return chosen, total, run(levels)[1]


def _predicted_up(fam, lad, levels, k, t_base, prep_s, growth, pix_growth):
    """Predicted full-render seconds of setting ``k`` one rung up from ``levels`` (0 before
    the ladder has a measured rung, so that its first rung up is run): ``t_base`` times the
    ladder's last growth; for a family with a ``prepare_work`` model, its base ``prepare``
    seconds scaled by that model and the pixels' seconds by their last growth, because a
    rung can change the scheme: radiosity at 12^3 -> 16^3 cells grew ~3x (all pairs), and in
    a slow phase of the machine (16^3: ~28 s) the 24^3 rung was predicted over the report's
    60 s budget at that growth and not run, although coarse-to-fine it costs less than 16^3
    (216 c^3 + (c/2)^6 pairs against c^6; its fixed row 11.9 s against 28.4 s), and
    nebula-shell's radiosity at 0.1 was refused (benchmarks/RESULTS_report.md)."""
    if k not in growth:
        return 0.0
    if fam.prepare_work is None:
        return t_base * growth[k]
    up = dict(levels)
    up[k] += 1
    st_b, st_u = ({q: v[x[q]] for q, v in lad.items()} for x in (levels, up))
    p_b = prep_s[tuple(levels[q] for q in lad)]
    ratio = fam.prepare_work(st_u) / max(fam.prepare_work(st_b), 1e-300)
    return p_b * ratio + (t_base - p_b) * pix_growth[k]


def _ladder_mc(pilot, fam, tol, rows, cols, w, passes=8):
    s = {k: v[0] for k, v in fam.dims.items()}
    integ, spp0 = fam.make(s)
    outs, run = [], 0.0
    for p in range(passes):
        img, t = pilot.pixels(integ, spp0, rows, cols, key=jax.random.fold_in(pilot.key, 1 + p))
        outs.append(img)
        run += t
    a = np.stack(outs)
    mean = a.mean(0)
    var_spp = a.var(0, ddof=1) * spp0  # per-sample variance of one pixel's estimate
    num = np.sum(w * np.sum(var_spp, -1))
    den = np.sum(w * np.sum(mean**2, -1))
    # x MC_MARGIN: next-event estimation near a point light is heavy-tailed, and 8 pilot
    # passes underestimate its variance (measured 8x on the homogeneous cube)
    spp = int(math.ceil(MC_MARGIN * num / ((SAFETY * tol) ** 2 * den))) if den > 0 else spp0
    spp = max(1, spp)
    n_pix = pilot.camera.height * pilot.camera.width
    secs = run / (passes * spp0 * len(rows)) * n_pix * spp
    return {"spp": spp}, SAFETY * tol, secs


def choose(scene, camera, tolerance, *, orders="all", pilot_pixels: int = 64, key=None,
           max_seconds: float = 3600.0) -> Choice:
    """The cheapest method and settings predicted to meet ``tolerance`` (relative L2 of the
    image); see the module docstring for the rule."""
    tol = check_tolerance(tolerance)
    orders = check_orders(orders)
    key = jax.random.key(12345) if key is None else key
    t_start = time.perf_counter()
    if scene.medium is None:
        raise ToleranceError("the scene has no medium: nothing for method='auto' to choose.")
    probe = _probe(scene, camera)
    fams = _families(scene, camera, orders, tol, probe)
    pilot = _Pilot(scene, camera, key)
    # preview at the cheapest settings (Monte Carlo at 4 spp if a candidate), for the pilot
    # weights only (its 1024-pixel render at 32 nodes had been most of the sky's pilot at 0.1)
    f0 = next((f for f in fams if not f.deterministic), fams[0])
    integ0, spp0 = f0.make({k: v[0] for k, v in f0.dims.items()})
    H, W = camera.height, camera.width
    rr, cc, expand = _preview_pixels(H, W, PREVIEW_PER_PILOT * pilot_pixels, pilot.focus)
    prev, _ = pilot.pixels(integ0, spp0 if f0.deterministic else 4, rr, cc)
    rows, cols, w = _pilot_sample(expand(prev), min(pilot_pixels, H * W))
    cands = []
    best = None
    fams = sorted(fams, key=lambda f: f.deterministic)  # Monte Carlo first: a cheap bound
    for fam in fams:
        if fam.deterministic:
            settings, err, secs = _ladder_det(pilot, fam, tol, rows, cols, w,
                                              best[3] if best is not None else max_seconds)
        else:
            settings, err, secs = _ladder_mc(pilot, fam, tol, rows, cols, w)
        ok = settings is not None and err <= SAFETY * tol * 1.0000001 and secs <= max_seconds
        cands.append({"method": fam.name, "settings": settings, "predicted_error": err,
                      "predicted_seconds": secs, "meets": ok})
        if ok and (best is None or secs < best[3]):
            best = (fam, settings, err, secs)
    wall = time.perf_counter() - t_start
    if best is None:
        raise ToleranceError(
            f"no method is predicted to reach tolerance={tol:g} within {max_seconds:g} s: "
            + "; ".join(f"{c['method']}: error {c['predicted_error']:.2g}, "
                        f"{c['predicted_seconds']:.3g} s" for c in cands))
    fam, settings, err, secs = best
    integ, spp = fam.make(settings)
    prepared = pilot.prepare(integ)[0] if fam.deterministic else None
    return Choice(fam.name, dict(settings), integ, spp, err, secs, pilot.run_s, fam.reason,
                  cands + [{"pilot_wall_s": wall, "pilot_compile_s": pilot.compile_s}],
                  prepared)


def render_auto(scene, camera, tolerance, *, orders="all", key=None, **kw):
    """Choose (see :func:`choose`) and render: returns (image, Choice)."""
    choice = choose(scene, camera, tolerance, orders=orders, key=key)
    key = jax.random.key(0) if key is None else key
    img = render(scene, camera, choice.integrator, spp=choice.spp, key=key, focus="lights",
                 focus_spp=choice.settings.get("focus_spp"), prepared=choice.prepared, **kw)
    return img, choice


def stream_error_estimate(diffs, lo=0.25, hi=0.75):
    """The predicted error of the finest of a doubling ladder of stream counts from its
    relative changes ``diffs`` (rung to rung, oldest first): d r / (1 - r), d the last change,
    r the ratio of the last two clipped to [lo, hi] (0.5 while only one exists)."""
    r = 0.5 if len(diffs) < 2 else float(np.clip(diffs[-1] / max(diffs[-2], 1e-300), lo, hi))
    return diffs[-1] * r / (1 - r)


def choose_planeparallel(layers, tolerance, *, nstrs=(4, 8, 16, 32, 64, 128), first=3,
                         **solve_kw):
    """A plane-parallel medium: the discrete-ordinates solver, streams doubled until the
    top-of-atmosphere radiances (``Solution.toa_up_I``) are predicted within ``tolerance``
    (relative L2). Returns (solution, Choice).

    Every rung is a full solve, so the finest one solved is the one returned, and its error
    is predicted from the last two: d r / (1 - r), d the relative change from the rung below,
    r the ratio of the last two changes clipped to [0.25, 0.75] (0.5 while only one exists),
    against ``SAFETY x tolerance`` as in :func:`choose`. The ``first`` rungs are solved in
    one compiled call (:func:`pmastro.planeparallel.solve_ladder`): a one-layer solve costs
    less than the Python around it."""
    from .planeparallel import solve, solve_ladder

    tol = check_tolerance(tolerance)
    if isinstance(first, bool) or not isinstance(first, int) or first < 1:
        raise ValueError(f"first={first!r} is not allowed: the number of rungs solved in the "
                         f"first call, an int >= 1.")
    target = SAFETY * tol
    t0 = time.perf_counter()
    sols = list(solve_ladder(layers, nstrs=nstrs[:first], **solve_kw))
    diffs = []
    for i, n in enumerate(nstrs):
        if i >= len(sols):
            sols.append(solve(layers, nstr=n, **solve_kw))
        if i == 0:
            continue
        a, b = (np.asarray(s.toa_up_I) for s in sols[i - 1:i + 1])
        diffs.append(float(np.linalg.norm(a - b) / np.linalg.norm(b)))
        err = stream_error_estimate(diffs)
        if err <= target and i + 1 >= min(first, len(nstrs)):
            ch = Choice("plane-parallel", {"nstr": n}, None, 1, err, float("nan"),
                        time.perf_counter() - t0,
                        "plane-parallel medium: discrete ordinates, streams doubled until the "
                        "predicted error of the last is within the tolerance")
            return sols[i], ch
    raise ToleranceError(f"plane-parallel: nstr={nstrs[-1]} is predicted to miss "
                         f"tolerance={tol:g} (last difference {diffs[-1]:.2g}).")
