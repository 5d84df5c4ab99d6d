"""Deterministic integrators: emission-absorption and single scattering by quadrature."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..lights import DirectionalLight, PointLight
from ..media._grid import trilinear_corners
from ..transmittance import AbstractDeterministicEstimator, RayMarching
from ._base import AbstractIntegrator, equiangular_frame, surface_distance, surface_visible
from ._lightcache import directional_light_tau, point_light_tau

_BIG = 1e30
# light caches from one bundle of rays: "grids" (media holding a voxel grid), "always", "never"
CACHE_BUNDLE = "grids"


def _bundled(medium):
    """Whether ``prepare`` builds the light cache from one bundle of rays (:mod:`._lightcache`)
    rather than by corner marches. By default only for media holding a voxel grid, where each
    sample is a gather: an analytic medium's samples are a few flops, and there the marches were
    the faster build (the built-in default spec's Gaussian shell, 64^3 cache, float32: 0.032-0.034
    s against 0.070-0.075 s, first calls with compilation 0.57-0.66 s against 1.7-2.0 s, where
    the ``lax.cond`` between the two builds compiles both; two rounds of
    ``benchmarks/scripts/light_cache_default_spec.py``)."""
    if CACHE_BUNDLE in ("always", "never"):
        return CACHE_BUNDLE == "always"
    from ..media import Grid, Sum

    members = medium.media if isinstance(medium, Sum) else (medium,)
    return any(isinstance(x, Grid) for x in members)


def _check_n(owner, n):
    if not isinstance(n, (int, np.integer)) or n < 1:
        raise ValueError(f"{owner}={n!r} must be an integer >= 1.")
    return int(n)


def _one_minus_exp_over(sig, dt):
    """(1 - exp(-sig dt)) / sig, = dt for sig -> 0 (no 0/0)."""
    x = sig * dt
    small = x < 1e-6
    safe = jnp.where(small, 1.0, sig)
    return jnp.where(small, dt * (1.0 - 0.5 * x), -jnp.expm1(-x) / safe)


def _van_leer(a, b):
    """The harmonic-mean slope ``2ab / (a + b)`` of two one-sided differences of the same sign,
    else 0 (van Leer's limiter): at most twice the smaller, so a linear reconstruction with
    it stays between the neighbours, and, unlike minmod, smooth wherever ``ab > 0``."""
    fi = jnp.finfo(a.dtype)
    pos = a * b > fi.tiny / fi.eps  # (tinier products: their derivatives would overflow)
    return jnp.where(pos, 2.0 * a * b / jnp.where(pos, a + b, 1.0), 0.0)


def _exp_step_sum(c, phi):
    """Sum over the nodes (axis 0) of the midpoint terms ``c_k exp(-phi_k)`` (``c`` >= 0:
    weight times the source without its transmittances; ``phi`` their optical depth, camera
    plus shadow; (n, ...)), each taken as the exact integral over its step (``s`` in
    [-1/2, 1/2] node spacings) of ``(c_k + gamma s) exp(-phi_k - beta s)``: ``phi`` linear at
    the slope of its neighbours, ``beta = (phi_{k+1} - phi_{k-1}) / 2`` (one-sided at the
    ends; ``|beta| / 2`` capped at ``phi_k``, so no step reaches a negative optical depth and
    nothing overflows), and ``c`` linear at the van Leer-limited slope ``gamma`` (0 at an
    extremum; ``c_k -+ gamma / 2`` stays between the neighbours, so >= 0). With ``u = beta/2``:

        int = exp(-phi_k) [c_k sinh(u) / u - gamma (u cosh u - sinh u) / (2 u^2)].

    The rule integrates (linear) x exp(linear) exactly. The midpoint rule, which it becomes as
    ``beta, gamma -> 0``, is exact only for linear integrands and loses everything once a step
    is optically thick: a homogeneous slab under a directional light (phi linear along the
    ray) at tau = 1e3 over 64 steps gave 5e-6 of the value, and is exact now at any node
    count. For smooth fields both are second order; the two correction terms are the
    ``phi'^2`` and ``c' phi'`` parts of the midpoint rule's O(h^2) error."""
    n = phi.shape[0]
    if n < 2:
        return jnp.sum(c * jnp.exp(-phi), axis=0)

    # One pass over the nodes carrying the two before: each node's term needs its neighbours,
    # and shifted copies (slices / concatenates) of c and phi made XLA fuse their producers
    # (node positions, optical depths, phase functions, density gathers) into every consumer:
    # the equiangular nodes' tan ran 10 times instead of 2, and the report's homog-single
    # render took 4-6x the midpoint rule's time (benchmarks/RESULTS_render.md). The loop's
    # inputs are materialised once.
    def body(carry, x):
        cp, pp, cc, pc, acc, k = carry
        cn, pn = x
        acc = jnp.where(k == 0, acc, acc + _step_term(cp, pp, cc, pc, cn, pn, k == 1))
        first = k == 0  # node 0 is its own left neighbour
        return (jnp.where(first, cn, cc), jnp.where(first, pn, pc), cn, pn, acc, k + 1), None

    z = jnp.zeros(c.shape[1:], jnp.result_type(c, phi))
    init = (z, z, z, z, z, jnp.asarray(0, jnp.int32))
    (cp, pp, cc, pc, acc, _), _ = jax.lax.scan(body, init, (c, phi))
    return acc + _step_term(cp, pp, cc, pc, cc, pc, True)  # the last node, one-sided


def _step_term(c_lo, p_lo, c, phi, c_hi, p_hi, end):
    """One node's term of :func:`_exp_step_sum` from its value and its neighbours' (``end``:
    a first or last node, whose missing neighbour is itself: one-sided slope)."""
    beta = jnp.where(end, 1.0, 0.5) * (p_hi - p_lo)
    u = jnp.minimum(0.5 * jnp.abs(beta), jnp.maximum(phi, 0.0))      # |u|, capped
    sgn = jnp.where(beta < 0, -1.0, 1.0)
    gamma = _van_leer(c_hi - c, c - c_lo)
    small = u < 1e-3
    us = jnp.where(small, 1.0, u)
    inv = 1.0 / us
    # exp(-phi) sinh(u)/u and exp(-phi) (u cosh u - sinh u) / (2 u^2) as exp(-(phi - u)) x
    # functions of e^{-2u}: phi - u >= 0 keeps both finite
    e1 = jnp.exp(-us)
    e2 = e1 * e1  # (not sqrt(e2) below: its derivative at an underflowed 0 is inf, then NaN)
    base = jnp.exp(-(phi - us))
    ephi = base * e1  # = exp(-phi) (also with the placeholder u = 1): no third exp
    h = 0.5 * base * inv
    sh = h * (1.0 - e2)
    cr = 0.5 * h * ((1.0 + e2) - (1.0 - e2) * inv)
    u2 = u * u
    sh = jnp.where(small, ephi * (1.0 + u2 / 6.0), sh)
    cr = jnp.where(small, ephi * u * (1.0 / 6.0 + u2 / 60.0), cr)
    return c * sh - sgn * gamma * cr


def _background(scene, direction, T_end, hit_surface, dtype):
    env = scene.environment
    if env is None:
        return jnp.zeros((scene.n_wavelengths,), dtype)
    return jnp.where(hit_surface, 0.0, T_end * scene.spectrum(env.radiance))


class EmissionAbsorption(AbstractIntegrator):
    """Emission and absorption only (no scattering): ``L = int T(t) emission(t) dt``.

    Midpoint steps with exponential integration inside each step (sigma_t and emission taken
    constant over the step): exact for a homogeneous medium, second order otherwise.
    """

    num_steps: int = eqx.field(static=True)

    def __init__(self, num_steps: int = 128):
        self.num_steps = _check_n("EmissionAbsorption.num_steps", num_steps)

    def check(self, scene):
        if scene.medium is None or not scene.medium.emits:
            raise TypeError("EmissionAbsorption needs an emitting medium in the scene.")

    def radiance(self, scene, origin, direction, key, prepared):
        medium = scene.medium
        t_surf = surface_distance(scene, origin, direction)
        t0, t1 = medium.segment(origin, direction, jnp.minimum(t_surf, _BIG))
        n = self.num_steps
        dt = (t1 - t0) / n
        ts = t0 + (jnp.arange(n, dtype=origin.dtype) + 0.5) * dt
        xs = origin[None, :] + ts[:, None] * direction[None, :]
        sig = jax.vmap(lambda x: scene.spectrum(medium.sigma_t(x)))(xs)
        eps = jax.vmap(lambda x: scene.spectrum(medium.emission(x)))(xs)
        tau_after = jnp.cumsum(sig * dt, axis=0)
        T_start = jnp.exp(-(tau_after - sig * dt))
        L = jnp.sum(T_start * eps * _one_minus_exp_over(sig, dt), axis=0)
        T_end = jnp.exp(-tau_after[-1])
        return L + _background(scene, direction, T_end, jnp.isfinite(t_surf), origin.dtype)


class SingleScattering(AbstractIntegrator):
    """Single scattering of the scene's point and directional lights by deterministic
    quadrature along the camera ray, with deterministic shadow rays; plus emission, the
    directly lit surface, and the attenuated environment.

    ``sampling``: "uniform" (midpoint steps), "equiangular" (nodes uniform in the angle
    subtended at the scene's single point light, Kulla & Fajardo 2012, which removes the
    1/r^2 peak of rays passing near a star) or "adaptive" (a 64-sample pilot pass of sigma_t,
    then midpoint nodes uniform in 0.7 x optical depth + 0.3 x length: for long rays through
    strongly varying media, e.g. horizontal views through an exponential atmosphere). Camera
    and shadow optical depths are closed form when the medium has them (``shadow`` is then
    unused); otherwise camera optical depth is integrated over the same nodes and shadow rays
    use ``shadow`` (default RayMarching(64)).
    Each node's step is integrated with its transmittances as exponentials of the optical
    depth's local slope (:func:`_exp_step_sum`): exact in a homogeneous medium under a
    directional light at any node count and optical depth (the midpoint rule it replaces gave
    5e-6 of the value at tau = 1e3 over 64 steps), second order otherwise.
    ``light_cache=R``: shadow optical depth of each light precomputed once per render on the
    (R + 1)^3 corners of R^3 cells over the medium's bounds and interpolated trilinearly,
    in transmittance or optical depth by the corners' curvature (:meth:`_cached_tau`; cost
    per camera node: one 8-corner lookup instead of a shadow march). In a voxel grid, for a point
    light strictly inside the box and for a directional light, the corners' optical depths come
    from one bundle of rays shared by all of them (:mod:`._lightcache`: ~6 R^3 and ~8 R^3
    medium samples, two-point Gauss-Legendre between the lattice's planes, instead of
    (R + 1)^3 marches of ``shadow``'s steps; exact in a homogeneous medium where the rays leave
    the box through the same face); otherwise (a star outside the box; analytic media, whose
    samples are cheap: :func:`_bundled`) each corner marches with ``shadow``. Measured by
    ``benchmarks/scripts/light_cache_cost.py`` and ``light_cache_bundle_error.py``
    (benchmarks/RESULTS_render.md).
    ``light_cache="auto"`` (default) uses 64^3 for media without closed-form optical depth
    and finite bounds, and none otherwise: on the nebula-shell scene it gave the same error
    against Mitsuba (rel L2 0.01193 vs 0.01191 with full 64-step shadow marches) at 1/24 of
    the time (measured with the former transmittance cache). ``light_cache=None`` marches
    every shadow ray.
    """

    num_steps: int = eqx.field(static=True)
    sampling: str = eqx.field(static=True)
    shadow: AbstractDeterministicEstimator
    light_cache: int | str | None = eqx.field(static=True)

    def __init__(self, num_steps: int = 128, *, sampling: str = "uniform", shadow=None,
                 light_cache: int | str | None = "auto"):
        self.num_steps = _check_n("SingleScattering.num_steps", num_steps)
        if sampling not in ("uniform", "equiangular", "adaptive"):
            raise ValueError(f"SingleScattering.sampling={sampling!r}; allowed: 'uniform', "
                             "'equiangular', 'adaptive'.")
        self.sampling = sampling
        self.shadow = RayMarching(64) if shadow is None else shadow
        if not isinstance(self.shadow, AbstractDeterministicEstimator):
            raise TypeError("SingleScattering.shadow must be a deterministic estimator "
                            "(Exact, GaussLegendre, RayMarching).")
        if light_cache == "auto" or light_cache is None:
            self.light_cache = light_cache
        else:
            self.light_cache = _check_n("SingleScattering.light_cache", light_cache)

    def check(self, scene):
        if scene.medium is None:
            raise TypeError("SingleScattering needs a medium in the scene.")
        if not scene.medium.scatters and not scene.medium.emits:
            raise TypeError("SingleScattering: the medium neither scatters nor emits; use "
                            "a transmittance estimator or EmissionAbsorption.")
        if self.sampling == "equiangular":
            pts = [li for li in scene.lights if isinstance(li, PointLight)]
            if len(pts) != 1:
                raise TypeError("SingleScattering(sampling='equiangular') needs exactly one "
                                f"point light, the scene has {len(pts)}.")

    # -- shadow transmittance --------------------------------------------------------------
    def _shadow_tau(self, medium, x, wi, dist):
        if medium.has_exact_optical_depth:
            t0, t1 = medium.segment(x, wi, jnp.minimum(dist, _BIG))
            return medium.optical_depth(x, wi, t0, t1)
        return self.shadow.optical_depth(medium, x, wi, jnp.minimum(dist, _BIG))[0]

    def _cache_resolution(self, scene):
        lc = self.light_cache
        if lc == "auto":
            from ..media import ExponentialAtmosphere, LayeredAtmosphere, Sum

            m = scene.medium
            members = m.media if isinstance(m, Sum) else (m,)
            # a 64^3 box over a planet's atmosphere would be far too coarse
            atmospheric = any(isinstance(x, (ExponentialAtmosphere, LayeredAtmosphere))
                              for x in members)
            lc = None if (atmospheric or m.has_exact_optical_depth) else 64
        return lc

    def prepare_key(self):
        # the light cache depends on its resolution and shadow estimator, not the camera nodes
        return ("single-scattering", self.light_cache, repr(self.shadow))

    def prepare(self, scene):
        """The light cache: each light's shadow optical depth ``tau`` on the (R + 1)^3 lattice
        of the corners of R^3 cells over the medium's bounds (lookups inside the bounds never
        clamp), its transmittance and a per-corner weight ``alpha`` (below), in one table
        (corners x 3 n_wl) read by one 8-corner gather per lookup (:meth:`_cached_tau`)."""
        r = self._cache_resolution(scene)
        if r is None or not scene.medium.scatters or not scene.delta_lights:
            return None
        medium = scene.medium
        box = medium.bounds
        c = [jnp.arange(r + 1, dtype=box.dtype) / r for _ in range(3)]
        z, y, x = jnp.meshgrid(c[2], c[1], c[0], indexing="ij")
        pts = box[0][None, None, None, :] + jnp.stack([x, y, z], -1) * (box[1] - box[0])[
            None, None, None, :]
        caches = []
        for light in scene.delta_lights:
            def tau_at(p, light=light):
                wi, _, dist = light.sample(p, None)
                return scene.spectrum(self._shadow_tau(medium, p, wi, dist))

            def marched(pts=pts, tau_at=tau_at):
                tau = jax.lax.map(jax.vmap(tau_at), pts.reshape(r + 1, -1, 3))  # rows of points
                return tau.reshape(r + 1, r + 1, r + 1, -1)

            if (isinstance(light, PointLight) and not medium.has_exact_optical_depth
                    and _bundled(medium)):
                # a star inside the box: one bundle of rays for all corners (~6 R^3 samples
                # instead of R^3 marches); outside it, corner by corner (the rays' entries
                # into the box would put kinks between the bundle's directions)
                def bundled(light=light):
                    t = point_light_tau(medium, light.position, r)
                    return jnp.broadcast_to(t, t.shape[:3] + (scene.n_wavelengths,))

                inside = jnp.all((light.position > box[0]) & (light.position < box[1]))
                tau = jax.lax.cond(inside, bundled, marched)
            elif (isinstance(light, DirectionalLight) and not medium.has_exact_optical_depth
                    and _bundled(medium)):  # parallel rays, one bundle
                t = directional_light_tau(medium, light.to_sun, r)
                tau = jnp.broadcast_to(t, t.shape[:3] + (scene.n_wavelengths,))
            else:
                tau = marched()
            # leading trilinear errors, per axis in lattice units: interpolating tau errs by
            # tau''/8 (relative, in T), interpolating T by (tau'^2 - tau'')/8
            e_tau = jnp.zeros_like(tau)
            e_T = jnp.zeros_like(tau)
            for ax in range(3):
                # linear extrapolation past the lattice's faces: no curvature there
                first = jax.lax.slice_in_dim(tau, 0, 2, axis=ax)
                last = jax.lax.slice_in_dim(tau, r - 1, r + 1, axis=ax)
                ext_lo = 2.0 * jax.lax.slice_in_dim(first, 0, 1, axis=ax) - \
                    jax.lax.slice_in_dim(first, 1, 2, axis=ax)
                ext_hi = 2.0 * jax.lax.slice_in_dim(last, 1, 2, axis=ax) - \
                    jax.lax.slice_in_dim(last, 0, 1, axis=ax)
                t = jnp.concatenate([ext_lo, tau, ext_hi], axis=ax)
                lo_ = jax.lax.slice_in_dim(t, 0, r + 1, axis=ax)
                hi_ = jax.lax.slice_in_dim(t, 2, r + 3, axis=ax)
                d1 = 0.5 * (hi_ - lo_)
                d2 = hi_ - 2.0 * tau + lo_
                e_tau = e_tau + jnp.abs(d2)
                e_T = e_T + jnp.abs(d1 * d1 - d2)
            # tau only where its error is clearly the smaller (a factor 4 in the leading term):
            # on nebula-shell's kinks at coarse caches an even share cost up to 1.5x in error
            # (+1e-12: below 1e-6 in optical depth the choice does not matter, and the ratio's
            # derivative stays finite in float32)
            alpha = e_T**2 / (e_T**2 + (4.0 * e_tau) ** 2 + 1e-12)
            caches.append(jnp.concatenate([tau, jnp.exp(-tau), alpha], -1).reshape(
                -1, 3 * tau.shape[-1]))
        return tuple(caches)

    def _cached_tau(self, scene, table, x):
        """Shadow optical depth from the light cache at ``x``: ``-ln`` of the blend
        ``(1 - alpha) T_lin + alpha exp(-tau_lin)``, ``T_lin`` the trilinear interpolate of the
        corners' transmittances, ``tau_lin`` that of their optical depths, ``alpha`` (also
        interpolated, so the blend is continuous; the corners' T are stored, so a lookup costs
        one exp and one log) from the two interpolants' leading errors,
        ``e_T = |tau'^2 - tau''|`` and ``e_tau = |tau''|`` (corner differences, summed over
        the axes): ``alpha = e_T^2 / (e_T^2 + (4 e_tau)^2)``.

        Interpolating ``tau`` is exact where it is linear, which an optically thick cell needs:
        a homogeneous slab of tau = 1e3 under the former 64^3 transmittance cache came out up
        to e^7 too bright (tests/render/test_thick.py). Interpolating ``T`` errs less across a
        thin medium's kinks: on nebula-shell the optical-depth cache alone had up to 2x the
        image error of the transmittance cache (benchmarks/RESULTS_render.md)."""
        r = round(table.shape[0] ** (1 / 3)) - 1
        box = scene.medium.bounds.astype(x.dtype)
        flat, w = trilinear_corners((x - box[0]) / (box[1] - box[0]) * r, (r + 1,) * 3)
        vals = table.at[flat].get(mode="promise_in_bounds")  # (8, 3 n_wl), one gather
        tau_lin, T_lin, alpha = jnp.split(jnp.dot(w, vals), 3)
        T = (1.0 - alpha) * T_lin + alpha * jnp.exp(-tau_lin)
        # where every corner's transmittance underflowed, the interpolated optical depth
        fi = jnp.finfo(T.dtype)
        lit = T > fi.tiny / fi.eps
        return jnp.where(lit, -jnp.log(jnp.where(lit, T, 1.0)), tau_lin)

    def _light_tau(self, scene, prepared, li, x, wi, dist):
        if prepared is not None:
            return self._cached_tau(scene, prepared[li], x) * jnp.ones((scene.n_wavelengths,),
                                                                        x.dtype)
        return scene.spectrum(self._shadow_tau(scene.medium, x, wi, dist))

    def _visible(self, scene, x, wi, dist):
        return surface_visible(scene, x, wi, dist)

    def _direct_parts(self, scene, prepared, x, direction):
        """``(P, tau)`` with ``P exp(-tau)`` the sigma_s-free in-scattered radiance
        ``sum_l p(cos) L_l T_l`` at one point: ``P = sum_l p L_l`` over the visible lights and
        ``tau`` their shadow optical depth (for several lights the effective one,
        ``-ln sum_l (p L_l / P) T_l``; 0 where no light is visible)."""
        ph = scene.medium.phase_at(x)
        cs, taus = [], []
        for li, light in enumerate(scene.delta_lights):
            wi, Li, dist = light.sample(x, None)
            vis = self._visible(scene, x, wi, dist)
            p = scene.spectrum(jnp.asarray(ph.eval(jnp.dot(wi, direction))))
            cs.append(jnp.where(vis, p * scene.spectrum(Li), 0.0))
            taus.append(self._light_tau(scene, prepared, li, x, wi, dist))
        if len(cs) == 1:
            return cs[0], taus[0]
        c, tau = jnp.stack(cs), jnp.stack(taus)
        P = jnp.sum(c, axis=0)
        lit = c > 0
        m = jnp.min(jnp.where(lit, tau, jnp.inf), axis=0)
        m = jnp.where(jnp.isfinite(m), m, 0.0)
        s = jnp.sum(c * jnp.exp(-(tau - m)), axis=0) / jnp.where(P > 0, P, 1.0)
        return P, jnp.where(P > 0, m - jnp.log(jnp.where(P > 0, s, 1.0)), 0.0)

    def _direct(self, scene, prepared, x, direction):
        """sigma_s-free in-scattered radiance sum_l p(cos) L_l T_l at one point."""
        P, tau = self._direct_parts(scene, prepared, x, direction)
        return P * jnp.exp(-tau)

    # -- camera ray ------------------------------------------------------------------------
    def _nodes(self, scene, origin, direction, t0, t1):
        n = self.num_steps
        k = (jnp.arange(n, dtype=origin.dtype) + 0.5) / n
        if self.sampling == "uniform":
            ts = t0 + k * (t1 - t0)
            return ts, jnp.full((n,), (t1 - t0) / n)
        if self.sampling == "adaptive":
            m = 64
            edges = t0 + (t1 - t0) * jnp.arange(m + 1, dtype=origin.dtype) / m
            mids = 0.5 * (edges[1:] + edges[:-1])
            sig = jax.vmap(lambda t: jnp.max(scene.medium.sigma_t(origin + t * direction)))(mids)
            sig = jax.lax.stop_gradient(sig)  # node placement is not differentiated
            c = jnp.concatenate([jnp.zeros((1,), sig.dtype), jnp.cumsum(sig)])
            tot = c[-1]
            frac = jnp.arange(m + 1, dtype=origin.dtype) / m
            F = jnp.where(tot > 0, 0.7 * c / jnp.where(tot > 0, tot, 1.0) + 0.3 * frac, frac)
            kb = jnp.arange(n + 1, dtype=origin.dtype) / n
            bounds = jnp.interp(kb, F, edges)
            ts = jnp.interp(k, F, edges)
            return ts, jnp.diff(bounds)
        light = next(li for li in scene.lights if isinstance(li, PointLight))
        tc, b, p0, p1 = equiangular_frame(origin, direction, light.position, t0, t1)
        phi = p0 + k * (p1 - p0)
        ts = tc + b * jnp.tan(phi)
        w = (p1 - p0) / n * (b * b + (ts - tc) ** 2) / b
        return ts, w

    def radiance(self, scene, origin, direction, key, prepared):
        medium = scene.medium
        dtype = origin.dtype
        t_surf = surface_distance(scene, origin, direction)
        t0, t1 = medium.segment(origin, direction, jnp.minimum(t_surf, _BIG))
        ts, w = self._nodes(scene, origin, direction, t0, t1)
        xs = origin[None, :] + ts[:, None] * direction[None, :]
        if medium.has_exact_optical_depth:
            tau = jax.vmap(lambda t: scene.spectrum(medium.optical_depth(origin, direction,
                                                                         t0, t)))(ts)
            tau_end = scene.spectrum(medium.optical_depth(origin, direction, t0, t1))
        else:
            sig = jax.vmap(lambda x: scene.spectrum(medium.sigma_t(x)))(xs)
            # trapezoid between nodes, constant extrapolation to the segment ends
            gaps = jnp.diff(ts)
            inc = 0.5 * (sig[1:] + sig[:-1]) * gaps[:, None]
            tau = jnp.concatenate([(sig[0] * (ts[0] - t0))[None], inc], 0)
            tau = jnp.cumsum(tau, axis=0)
            tau_end = tau[-1] + sig[-1] * (t1 - ts[-1])
        # each term's transmittances integrated over its step as exponentials (_exp_step_sum)
        L = jnp.zeros(tau.shape[1:], dtype)
        if medium.scatters and scene.delta_lights:
            ss = jax.vmap(lambda x: scene.spectrum(medium.sigma_s(x)))(xs)
            P, tau_l = jax.vmap(lambda x: self._direct_parts(scene, prepared, x, direction))(xs)
            L = L + _exp_step_sum(w[:, None] * ss * P, tau + tau_l)
        if medium.emits:
            eps = jax.vmap(lambda x: scene.spectrum(medium.emission(x)))(xs)
            L = L + _exp_step_sum(w[:, None] * eps, tau)
        T_end = jnp.exp(-tau_end)
        hit = jnp.isfinite(t_surf)
        if scene.surface is not None and scene.delta_lights:
            L = L + jnp.where(hit, T_end * self._surface(scene, origin + t_surf * direction),
                              0.0)
        return L + _background(scene, direction, T_end, hit, dtype)

    def _surface(self, scene, x):
        """Directly lit Lambertian surface radiance at ``x``. Its shadow rays start at ``x``
        itself: no surface is tested for them (the cosine ends the light at the horizon), and the
        media stay whole along a ray leaving the ground (``ExponentialAtmosphere.segment``).
        Pushed off the surface, the shadow ray misses the air below its start: 128 m made the
        sunlit ground of models/atmospheres/orbit.toml 3.9 % too bright at 420 nm under a sun
        60 deg from the zenith, in float64 (tests/render/test_sky.py)."""
        surf = scene.surface
        nrm = surf.normal(x)
        alb = scene.spectrum(surf.albedo_at(x))
        total = jnp.zeros((scene.n_wavelengths,), x.dtype)
        for light in scene.delta_lights:
            wi, Li, dist = light.sample(x, None)
            cos = jnp.maximum(jnp.dot(nrm, wi), 0.0)
            T = jnp.ones((scene.n_wavelengths,), x.dtype)
            if scene.medium is not None:
                T = jnp.exp(-scene.spectrum(self._shadow_tau(scene.medium, x, wi, dist)))
            total = total + scene.spectrum(Li) * cos * T
        return alb / jnp.pi * total
