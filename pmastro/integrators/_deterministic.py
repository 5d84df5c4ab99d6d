"""Deterministic integrators: emission-absorption and single scattering by quadrature."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..lights import PointLight
from ..media import Grid
from ..transmittance import AbstractDeterministicEstimator, RayMarching
from ._base import AbstractIntegrator, surface_distance, surface_visible

_BIG = 1e30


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
    ``light_cache=R``: shadow transmittance of each light precomputed once per render on an
    R^3 grid over the medium's bounds and interpolated trilinearly (cost per camera node: one
    lookup instead of a shadow march). ``light_cache="auto"`` (default) uses 64^3 for media
    without closed-form optical depth and finite bounds, and none otherwise: on the
    nebula-shell scene it gives the same error against Mitsuba (rel L2 0.01193 vs 0.01191
    with full 64-step shadow marches) at 1/24 of the time. ``light_cache=None`` marches every
    shadow ray.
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
        r = self._cache_resolution(scene)
        if r is None or not scene.medium.scatters or not scene.delta_lights:
            return None
        medium = scene.medium
        box = medium.bounds
        c = [(jnp.arange(r, dtype=box.dtype) + 0.5) / r for _ in range(3)]
        z, y, x = jnp.meshgrid(c[2], c[1], c[0], indexing="ij")
        pts = box[0][None, None, None, :] + jnp.stack([x, y, z], -1) * (box[1] - box[0])[
            None, None, None, :]
        vols = []
        for light in scene.delta_lights:
            def T_at(p, light=light):
                wi, _, dist = light.sample(p, None)
                return jnp.exp(-self._shadow_tau(medium, p, wi, dist))

            T = jax.lax.map(jax.vmap(T_at), pts.reshape(r, -1, 3))  # rows of points
            T = T.reshape(r, r, r, -1)
            vols.append(tuple(Grid(T[..., k], box, sigma_t=1.0, majorant_block=r)
                              for k in range(T.shape[-1])))
        return tuple(vols)

    def _light_T(self, scene, prepared, li, light, x, wi, dist):
        if prepared is not None:
            return jnp.stack([g.density_at(x) for g in prepared[li]]) * jnp.ones(
                (scene.n_wavelengths,), x.dtype)
        return jnp.exp(-scene.spectrum(self._shadow_tau(scene.medium, x, wi, dist)))

    def _visible(self, scene, x, wi, dist):
        return surface_visible(scene, x, wi, dist)

    def _direct(self, scene, prepared, x, direction):
        """sigma_s-free in-scattered radiance sum_l p(cos) L_l T_l at one point."""
        medium = scene.medium
        ph = medium.phase_at(x)
        total = jnp.zeros((scene.n_wavelengths,), x.dtype)
        for li, light in enumerate(scene.delta_lights):
            wi, Li, dist = light.sample(x, None)
            T = self._light_T(scene, prepared, li, light, x, wi, dist)
            vis = self._visible(scene, x, wi, dist)
            p = scene.spectrum(jnp.asarray(ph.eval(jnp.dot(wi, direction))))
            total = total + jnp.where(vis, p * scene.spectrum(Li) * T, 0.0)
        return total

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
        tc = jnp.dot(light.position - origin, direction)
        perp = origin + tc * direction - light.position
        b = jnp.sqrt(jnp.maximum(jnp.dot(perp, perp), 1e-24))
        p0 = jnp.arctan((t0 - tc) / b)
        p1 = jnp.arctan((t1 - tc) / b)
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
        T = jnp.exp(-tau)
        src = jnp.zeros_like(T)
        if medium.scatters and scene.delta_lights:
            ss = jax.vmap(lambda x: scene.spectrum(medium.sigma_s(x)))(xs)
            direct = jax.vmap(lambda x: self._direct(scene, prepared, x, direction))(xs)
            src = src + ss * direct
        if medium.emits:
            src = src + jax.vmap(lambda x: scene.spectrum(medium.emission(x)))(xs)
        L = jnp.sum(w[:, None] * T * src, axis=0)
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
