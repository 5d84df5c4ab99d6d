"""Volumetric path tracing: null-collision free flights, next-event estimation with
ratio-tracked shadow rays, Russian roulette, a bounce cap; spectral throughout."""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._rng import _pcg, seed_from_key, uniform
from ..geometry import direction_from_cos
from ..lights import PointLight
from ..transmittance._tracking import track
from ._base import (
    AbstractIntegrator,
    equiangular_frame,
    ray_offset,
    surface_distance,
    surface_visible,
)

_BIG = 1e30


class _P(NamedTuple):
    x: jnp.ndarray
    d: jnp.ndarray
    w: jnp.ndarray
    L: jnp.ndarray
    depth: jnp.ndarray
    t: jnp.ndarray
    t_end: jnp.ndarray
    piece_end: jnp.ndarray
    mu: jnp.ndarray
    hits_surface: jnp.ndarray
    new_segment: jnp.ndarray
    alive: jnp.ndarray
    i: jnp.ndarray


def spectral_event(w, sig_s, sig_n, mu_safe):
    """Event choice at a tentative collision of spectral tracking (Kutz et al. 2017): the
    probability of a real scattering ``p_s`` from the wavelength-averaged throughput-weighted
    coefficients, and every wavelength's weight after a scattering (``w_s``) or a null event
    (``w_n``) corrected by the ratio. Returns (p_s, w_s, w_n, total weight of both events)."""
    c_s = jnp.mean(jnp.abs(w) * sig_s)
    c_n = jnp.mean(jnp.abs(w) * sig_n)
    tot = c_s + c_n
    p_s = jnp.where(tot > 0, c_s / jnp.where(tot > 0, tot, 1.0), 0.0)
    w_s = w * sig_s / (mu_safe * jnp.where(p_s > 0, p_s, 1.0))
    w_n = w * sig_n / (mu_safe * jnp.where(p_s < 1, 1.0 - p_s, 1.0))
    return p_s, w_s, w_n, tot


def _check_profile(owner, profile_cells, defensive):
    if isinstance(profile_cells, bool) or not isinstance(profile_cells, (int, np.integer)) \
            or profile_cells < 1:
        raise ValueError(f"{owner}.profile_cells={profile_cells!r} must be an integer >= 1.")
    if isinstance(defensive, bool) or not isinstance(defensive, (int, float)) or not (
            0.0 < defensive <= 1.0):
        raise ValueError(f"{owner}.defensive={defensive!r} must be a number in (0, 1]: the "
                         "floor of the coarse profile, as a share of its mean, that keeps the "
                         "estimator unbiased where the profile misses the medium.")


class PathTracer(AbstractIntegrator):
    """Unbiased volumetric path tracer (for a finite ``max_bounces``: unbiased for paths of at
    most that many scattering vertices).

    Free flights: null-collision tracking against the medium's piecewise majorant (max over
    wavelengths); at a tentative collision the event (real scattering or null) is chosen with
    probabilities proportional to the wavelength-averaged throughput-weighted coefficients and
    every wavelength's weight is corrected by the ratio (spectral tracking, Kutz et al. 2017,
    "Spectral and decomposition tracking for rendering heterogeneous volumes", ACM TOG 36(4));
    absorption is carried in the weights (sigma_s + sigma_n < majorant). Emission is collected
    at every tentative collision (``w * emission / majorant``). Next-event estimation to every
    point/directional light at each real scattering vertex and surface hit, with ratio-tracked
    shadow rays; the environment light is reached by escaping paths. Russian roulette from
    ``rr_depth`` on. ``max_bounces = 1`` is single scattering (Mitsuba's max_depth = 2).

    ``nee``: where the delta lights' direct light is estimated.

    - ``"vertex"`` (default): at each real scattering vertex, as above.
    - ``"segment"``: along each flight instead. Every flight (the camera ray's and each
      scattered direction's) takes one forced point inside its medium segment from the
      one-sample mixture of :class:`SingleScatteringMC` (a free flight in a coarse copy of the
      medium, and equiangular sampling about the first point light, Kulla & Fajardo 2012), and
      adds ``w T sigma_s sum_l p L_l T_l / p_mix``; the walk then goes on by tracking as
      before, without NEE at its vertices, so each scattering order is counted once. Near a
      point light inside the medium the vertex estimate ``~ 1 / r^2`` at vertices of bounded
      density has infinite variance (E[r^-4] over a ball diverges as 1 / r_min); on the
      equiangular flight the 1 / r^2 cancels against the density, leaving ``~ 1 / b`` (b the
      flight's closest approach), whose second moment diverges only logarithmically. Camera
      and shadow transmittances are exact where the medium has closed-form optical depth,
      else ratio-tracked. With a point light, each new direction at a vertex is drawn from
      a one-sample mixture (balance heuristic) of the phase function and a lobe about the
      direction to the first point light, uniform in the angle theta from it (density
      ``1 / (2 pi^2 sin theta)`` per sr): the next flight's direct light ~ 1 / b = 1 / (r sin
      theta) then has weight ~ 1 / r (r the vertex's distance from the light), whose second
      moment over vertices of bounded density is finite (the second order; the vertices that
      follow a flight drawn toward the star crowd about it with density ~ 1 / r, which leaves
      the higher orders a logarithmic divergence). Unbiased like the vertex form; each event
      costs one forced point (``profile_cells`` coefficient look-ups and a second
      transmittance) more. Measured on the homogeneous cube with its star at the centre
      (``pmastro bench report``, benchmarks/RESULTS_report.md): 0.14 relative L2 at 256 spp
      in 4.5 s against 0.37 in 1.1 s for the vertex form; in nebula-shell, whose star sits in
      an empty cavity, the vertex form is the cheaper (``pmastro.auto`` picks by that).
    """

    max_bounces: int = eqx.field(static=True)
    min_order: int = eqx.field(static=True)
    rr_depth: int = eqx.field(static=True)
    max_events: int = eqx.field(static=True)
    shadow_max_events: int = eqx.field(static=True)
    nee: str = eqx.field(static=True)
    profile_cells: int = eqx.field(static=True)
    defensive: float = eqx.field(static=True)
    deterministic = False

    def __init__(self, max_bounces: int = 64, *, rr_depth: int = 5, max_events: int = 4096,
                 shadow_max_events: int = 1024, min_order: int = 0, nee: str = "vertex",
                 profile_cells: int = 32, defensive: float = 0.1):
        for name, v in (("max_bounces", max_bounces), ("rr_depth", rr_depth),
                        ("max_events", max_events), ("shadow_max_events", shadow_max_events)):
            if not isinstance(v, (int, np.integer)) or v < 1:
                raise ValueError(f"PathTracer.{name}={v!r} must be an integer >= 1.")
        if not isinstance(min_order, (int, np.integer)) or not 0 <= min_order <= max_bounces:
            raise ValueError(f"PathTracer.min_order={min_order!r} must be an integer in "
                             f"[0, max_bounces={max_bounces}].")
        if nee not in ("vertex", "segment"):
            raise ValueError(f"PathTracer.nee={nee!r} is not allowed: 'vertex' (next-event "
                             f"estimation at scattering vertices) or 'segment' (along each "
                             f"flight, equiangular about a point light).")
        _check_profile(type(self).__name__, profile_cells, defensive)
        self.nee = nee
        self.profile_cells = int(profile_cells)
        self.defensive = float(defensive)
        self.min_order = int(min_order)
        self.max_bounces = int(max_bounces)
        self.rr_depth = int(rr_depth)
        self.max_events = int(max_events)
        self.shadow_max_events = int(shadow_max_events)

    def check(self, scene):
        if scene.medium is None and scene.surface is None:
            raise TypeError("PathTracer needs a medium or a surface in the scene.")

    def _transmittance(self, scene, x, d, t, seed, max_events):
        """T from x to x + t d: exact where the medium has closed-form optical depth (ratio
        tracking under a tight majorant is a 0-or-1 estimate: a draft that tracked them had
        1.8x the path tracer's error on the homogeneous cube), else ratio tracking."""
        medium = scene.medium
        if medium.has_exact_optical_depth:
            a, b = medium.segment(x, d, jnp.minimum(t, _BIG))
            return jnp.exp(-scene.spectrum(medium.optical_depth(x, d, a, b)))
        s = track(medium, x, d, jnp.minimum(t, _BIG), None, mode="ratio",
                  max_events=max_events, loop="while", seed=seed)
        return scene.spectrum(s.w)

    def _forced_point(self, scene, origin, direction, t0, t1, u_pick, u_t):
        """One distance ``t`` in the medium segment ``[t0, t1]`` of the ray and its density
        under the one-sample mixture described in :class:`SingleScatteringMC`. Returns (t,
        pdf, ok): ``ok`` false where the segment is empty or the density is not positive."""
        dtype = origin.dtype
        medium = scene.medium
        length = jnp.maximum(t1 - t0, 0.0)
        inside = length > 0
        len_safe = jnp.where(inside, length, 1.0)
        # free flight in a coarse copy of the medium: sigma_t (max over wavelengths) at the
        # midpoints of K equal cells, floored at ``defensive`` x their mean (a feature between
        # the midpoints of an empty-looking cell keeps a positive density: unbiased), p ~
        # sigma_hat T_hat
        K = self.profile_cells
        h = len_safe / K
        mids = t0 + (jnp.arange(K, dtype=dtype) + 0.5) * h
        sig = jax.lax.stop_gradient(jax.vmap(
            lambda tt: jnp.max(scene.spectrum(medium.sigma_t(origin + tt * direction))))(mids))
        sig = jnp.maximum(sig, self.defensive * jnp.mean(sig))
        c = jnp.concatenate([jnp.zeros((1,), dtype), jnp.cumsum(sig * h)])
        has = c[-1] > 0
        a = -jnp.expm1(-jnp.where(has, c[-1], 1.0))  # 1 - exp(-tau_hat), exact as tau -> 0

        def p_flight(t):
            k = jnp.clip(jnp.floor((t - t0) / h), 0, K - 1).astype(jnp.int32)
            pp = sig[k] * jnp.exp(-(c[k] + sig[k] * (t - t0 - k * h))) / a
            return jnp.where(has, pp, 1.0 / len_safe)  # nothing seen: uniform

        def draw_flight(u):
            tau = -jnp.log1p(-u * a)
            k = jnp.clip(jnp.searchsorted(c, tau, side="right") - 1, 0, K - 1)
            t = t0 + k * h + (tau - c[k]) / jnp.where(sig[k] > 0, sig[k], 1.0)
            return jnp.where(has, jnp.clip(t, t0, t1), t0 + u * length)

        points = [li for li in scene.lights if isinstance(li, PointLight)]
        if points:
            tc, b, th0, th1 = equiangular_frame(origin, direction,
                                                points[0].position.astype(dtype), t0,
                                                jnp.minimum(t1, _BIG))
            dth = jnp.where(th1 > th0, th1 - th0, 1.0)

            def p_eq(t):
                return b / (dth * (b * b + (t - tc) ** 2))

            t_eq = tc + b * jnp.tan(th0 + u_t * (th1 - th0))
            t = jnp.where(u_pick < 0.5, t_eq, draw_flight(u_t))
            t = jnp.clip(t, t0, jnp.maximum(t1, t0))
            pdf = 0.5 * (p_eq(t) + p_flight(t))
        else:
            t = draw_flight(u_t)
            pdf = p_flight(t)
        return t, pdf, inside & (pdf > 0) & jnp.isfinite(pdf)

    def _forced_estimate(self, scene, origin, direction, t0, t1, seed, emission):
        """At one forced point of the flight's medium segment ``[t0, t1]``: ``T(t0, t)
        (sigma_s(x) sum_l p L_l T_l [+ emission(x)]) / p(t)``, the delta lights' singly
        scattered light (and the emission where ``emission``)."""
        dtype = origin.dtype
        medium = scene.medium
        t, pdf, ok = self._forced_point(scene, origin, direction, t0, t1,
                                        uniform(seed, 0, dtype), uniform(seed, 1, dtype))
        x = origin + t * direction
        T = self._transmittance(scene, origin, direction, t, _pcg(seed ^ jnp.uint32(0x68E31DA4)),
                                self.max_events)
        src = jnp.zeros((scene.n_wavelengths,), dtype)
        if medium.scatters and scene.delta_lights:
            ss = scene.spectrum(medium.sigma_s(x))
            src = src + self._nee_medium(scene, x, direction, ss, _pcg(seed ^ jnp.uint32(7)))
        if emission:
            src = src + scene.spectrum(medium.emission(x))
        return jnp.where(ok, T * src / jnp.where(ok, pdf, 1.0), 0.0)

    def _shadow_exact(self, scene, x, wi, dist, seed):
        """Shadow transmittance, exact where the optical depth is closed form (else ratio
        tracking), and 0 behind the surface."""
        T = self._transmittance(scene, x, wi, dist, seed, self.shadow_max_events)
        if scene.surface is not None:
            T = jnp.where(surface_visible(scene, x, wi, dist), T, 0.0)
        return T

    def _shadow(self, scene, x, wi, dist, seed):
        if self.nee == "segment":
            return self._shadow_exact(scene, x, wi, dist, seed)
        n = scene.n_wavelengths
        T = jnp.ones((n,), x.dtype)
        if scene.medium is not None:
            s = track(scene.medium, x, wi, jnp.minimum(dist, _BIG), None, mode="ratio",
                      max_events=self.shadow_max_events, loop="while", seed=seed)
            T = scene.spectrum(s.w)
        if scene.surface is not None:
            T = jnp.where(surface_visible(scene, x, wi, dist), T, 0.0)
        return T

    def _nee_medium(self, scene, x, d, w, seed):
        ph = scene.medium.phase_at(x)
        L = jnp.zeros((scene.n_wavelengths,), x.dtype)
        for k, light in enumerate(scene.delta_lights):
            wi, Li, dist = light.sample(x, None)
            T = self._shadow(scene, x, wi, dist, _pcg(seed ^ jnp.uint32(0x9E3779B9 * (k + 1))))
            p = scene.spectrum(jnp.asarray(ph.eval(jnp.dot(wi, d))))
            L = L + w * p * scene.spectrum(Li) * T
        return L

    def _nee_surface(self, scene, x, w, seed, ref=None):
        surf = scene.surface
        nrm = surf.normal(x)
        alb = scene.spectrum(surf.albedo_at(x))
        L = jnp.zeros((scene.n_wavelengths,), x.dtype)
        for k, light in enumerate(scene.delta_lights):
            wi, Li, dist = light.sample(x, None)
            cos = jnp.maximum(jnp.dot(nrm, wi), 0.0)
            T = self._shadow(scene, x + ray_offset(x, ref) * nrm, wi, dist,
                             _pcg(seed ^ jnp.uint32(0x85EBCA6B * (k + 1))))
            L = L + w * alb / jnp.pi * cos * scene.spectrum(Li) * T
        return L

    def radiance(self, scene, origin, direction, key, prepared):
        dtype = origin.dtype
        n = scene.n_wavelengths
        seed = seed_from_key(key)
        medium = scene.medium
        env = scene.environment

        def u(s, k):
            return uniform(seed, s.i * jnp.uint32(8) + jnp.uint32(k), dtype)

        def start_segment(s: _P) -> _P:
            t_surf = surface_distance(scene, s.x, s.d)
            if medium is None:
                t0 = jnp.zeros((), dtype)
                t1 = jnp.zeros((), dtype)
                end, mu = t1, jnp.zeros((), dtype)
            else:
                t0, t1 = medium.segment(s.x, s.d, jnp.minimum(t_surf, _BIG))
                maj, _, tn = medium.majorant_at(s.x, s.d, t0, t1)
                end = jnp.minimum(tn, t1)
                mu = jnp.max(scene.spectrum(maj))
            # past the medium the ray goes on to the surface (or escapes)
            return s._replace(t=t0, t_end=t1, piece_end=end, mu=jax.lax.stop_gradient(mu),
                              hits_surface=jnp.isfinite(t_surf) & (t_surf >= t1),
                              new_segment=jnp.array(False))

        def finish_segment(s: _P):
            """The flight left the medium: hit the surface or escape."""
            L = s.L
            if env is not None:
                counted = (~s.hits_surface) & (s.depth >= self.min_order)
                L = L + jnp.where(counted, s.w * scene.spectrum(env.radiance), 0.0)
            alive = jnp.array(False)
            x, d, w, depth = s.x, s.d, s.w, s.depth
            if scene.surface is not None:
                t_s = surface_distance(scene, s.x, s.d)
                xh = s.x + t_s * s.d
                hit = s.hits_surface & jnp.isfinite(t_s)
                Ls = self._nee_surface(scene, xh, s.w, _pcg(seed ^ (s.i * jnp.uint32(3))), s.x)
                L = L + jnp.where(hit & (s.depth + 1 >= self.min_order), Ls, 0.0)
                # cosine-weighted bounce: weight *= albedo
                nrm = scene.surface.normal(xh)
                cu = jnp.sqrt(u(s, 5))
                new_d = direction_from_cos(nrm, cu, 2 * jnp.pi * u(s, 6))
                alb = scene.spectrum(scene.surface.albedo_at(xh))
                can = hit & (s.depth + 1 < self.max_bounces)
                alive = can
                x = jnp.where(can, xh + ray_offset(xh, s.x) * nrm, x)
                d = jnp.where(can, new_d, d)
                w = jnp.where(can, w * alb, w)
                depth = jnp.where(hit, depth + 1, depth)
            return s._replace(L=L, alive=alive, x=x, d=d, w=w, depth=depth,
                              new_segment=jnp.array(True))

        seg_nee = (self.nee == "segment" and medium is not None and medium.scatters
                   and bool(scene.delta_lights))
        points = [li for li in scene.lights if isinstance(li, PointLight)]
        # the star's lobe at vertices (``nee = "segment"`` with a point light: docstring)
        guide = points[0].position.astype(dtype) if seg_nee and points else None

        def body(s: _P) -> _P:
            # (a select, not a cond: under vmap a cond runs both branches anyway)
            was_new = s.new_segment
            s = jax.tree_util.tree_map(lambda a, b: jnp.where(was_new, a, b),
                                       start_segment(s), s)
            if seg_nee:  # this flight's direct light: scattering order depth + 1
                Ld = self._forced_estimate(scene, s.x, s.d, s.t, s.t_end,
                                           _pcg(seed ^ jnp.uint32(0x2545F491) ^ s.i), False)
                s = s._replace(L=s.L + jnp.where(was_new & (s.depth + 1 >= self.min_order),
                                                 s.w * Ld, 0.0))
            has_mu = s.mu > 0
            dt = -jnp.log(u(s, 0)) / jnp.where(has_mu, s.mu, 1.0)
            t_c = jnp.where(has_mu, s.t + dt, jnp.inf)
            crosses = t_c >= s.piece_end
            seg_done = crosses & (s.piece_end >= s.t_end)
            # -- crossing a majorant piece inside the segment
            if medium is not None:
                maj, _, tn = medium.majorant_at(s.x, s.d, s.piece_end, s.t_end)
                mu_n = jax.lax.stop_gradient(jnp.max(scene.spectrum(maj)))
                end_n = jnp.minimum(tn, s.t_end)
            else:
                mu_n, end_n = s.mu, s.piece_end
            crossed = s._replace(t=s.piece_end, piece_end=end_n, mu=mu_n)
            # -- tentative collision
            xc = s.x + jnp.where(crosses, s.t, t_c) * s.d
            if medium is not None:
                sig_t = scene.spectrum(medium.sigma_t(xc))
                sig_s = (scene.spectrum(medium.sigma_s(xc)) if medium.scatters
                         else jnp.zeros((n,), dtype))
                mu_safe = jnp.where(has_mu, s.mu, 1.0)
                sig_n = jnp.maximum(s.mu - sig_t, 0.0)
                p_s, w_s, w_n, tot = spectral_event(s.w, sig_s, sig_n, mu_safe)
                scatter = u(s, 1) < p_s
                L_em = s.L
                if medium.emits:
                    L_em = L_em + jnp.where(s.depth >= self.min_order, s.w * scene.spectrum(
                        medium.emission(xc)) / mu_safe, 0.0)
                dead = tot <= 0  # nothing can happen: absorbed for sure
                # null event: keep flying
                nulled = s._replace(t=t_c, w=w_n, L=L_em, alive=~dead)
                # real scattering: NEE, then a new direction
                depth = s.depth + 1
                Lnee = (self._nee_medium(scene, xc, s.d, w_s, _pcg(seed ^ s.i))
                        if medium.scatters and not seg_nee else jnp.zeros((n,), dtype))
                ph = medium.phase_at(xc) if medium.scatters else None
                if ph is not None and guide is not None:
                    # one-sample mixture of the phase function and the star's lobe
                    to_l = guide - xc
                    axis = to_l / jnp.maximum(jnp.linalg.norm(to_l), 1e-30)
                    use_ph = u(s, 7) < 0.5
                    c_ph = ph.sample_cos_theta(u(s, 2))
                    c_g = jnp.cos(jnp.pi * u(s, 2))
                    new_d = direction_from_cos(jnp.where(use_ph, s.d, axis),
                                               jnp.where(use_ph, c_ph, c_g),
                                               2 * jnp.pi * u(s, 3))
                    mu_cos = jnp.clip(jnp.dot(new_d, s.d), -1.0, 1.0)
                    # |d x axis|: sin theta to the last bit near theta = 0, where the
                    # weight ~ sin theta must cancel the next flight's 1 / b = 1 / (r sin theta)
                    sin_g = jnp.linalg.norm(jnp.cross(new_d, axis))
                    p_g = 1.0 / (2 * jnp.pi**2 * jnp.maximum(sin_g, 1e-30))
                    pdf = 0.5 * ph.pdf(mu_cos) + 0.5 * p_g
                    w_new = w_s * scene.spectrum(jnp.asarray(ph.eval(mu_cos))) / pdf
                elif ph is not None:
                    mu_cos = ph.sample_cos_theta(u(s, 2))
                    new_d = direction_from_cos(s.d, mu_cos, 2 * jnp.pi * u(s, 3))
                    ratio = scene.spectrum(jnp.asarray(ph.eval(mu_cos))) / ph.pdf(mu_cos)
                    w_new = w_s * ratio
                else:
                    new_d, w_new = s.d, w_s
                go_on = depth < self.max_bounces
                # Russian roulette
                q = jnp.clip(jnp.max(jnp.abs(w_new)), 0.05, 0.95)
                rr = depth >= self.rr_depth
                survive = jnp.where(rr, u(s, 4) < q, True)
                w_new = jnp.where(rr, w_new / q, w_new)
                Lnee = jnp.where(depth >= self.min_order, Lnee, 0.0)
                scattered = s._replace(
                    x=xc, d=new_d, w=w_new, L=L_em + Lnee, depth=depth,
                    alive=go_on & survive & ~dead, new_segment=jnp.array(True))
                collided = jax.tree_util.tree_map(
                    lambda a, b: jnp.where(scatter, a, b), scattered, nulled)
            else:
                collided = s
            finished = finish_segment(s)
            out = jax.tree_util.tree_map(
                lambda f, c, k: jnp.where(seg_done, f, jnp.where(crosses, c, k)),
                finished, crossed, collided)
            return out._replace(i=s.i + jnp.uint32(1))

        init = _P(x=origin, d=direction, w=jnp.ones((n,), dtype), L=jnp.zeros((n,), dtype),
                  depth=jnp.int32(0), t=jnp.zeros((), dtype), t_end=jnp.zeros((), dtype),
                  piece_end=jnp.zeros((), dtype), mu=jnp.zeros((), dtype),
                  hits_surface=jnp.array(False), new_segment=jnp.array(True),
                  alive=jnp.array(True), i=jnp.uint32(0))
        out = jax.lax.while_loop(lambda s: s.alive & (s.i < self.max_events), body, init)
        return out.L


class SingleScatteringMC(PathTracer):
    """Monte Carlo single scattering with a forced collision: each camera sample takes one
    distance ``t`` inside the ray's medium segment ``[t0, t1]`` (every sample scatters, however
    thin the medium), from a one-sample mixture, balance heuristic (Veach 1997, ch. 9), of

    - a free flight in a coarse copy of the medium: ``sigma_t`` (max over wavelengths) at the
      midpoints of ``profile_cells`` equal cells of the segment, floored at ``defensive`` x
      their mean so that a feature between the midpoints of an empty-looking cell keeps a
      positive density (unbiased), ``p(t) ~ sigma_hat(t) exp(-tau_hat(t))`` normalised over
      the segment (``1 - exp(-tau_hat)`` by expm1): samples where the medium is and its
      transmittance still is (exact free flights in a homogeneous medium; a draft at the first
      majorant piece's rate instead had 4x the path tracer's error on nebula-shell, the
      samples falling in the empty margin);
    - equiangular sampling about the scene's first point light, ``p(t) = b / ((theta1 -
      theta0) (b^2 + (t - tc)^2))`` (Kulla & Fajardo 2012, "Importance sampling techniques for
      path tracing in participating media", EGSR): the 1/r^2 of rays passing near a star,

    and estimates ``T(t0, t) (sigma_s(x) sum_l p L_l T_l + emission(x)) / p_mix(t)``, the
    camera and shadow transmittances by ratio tracking (unbiased), plus the transmitted
    environment and the directly lit surface (a ratio-tracked transmittance to the segment's
    end). Unbiased for single scattering (the path tracer's ``max_bounces = 1``), with a
    relative error independent of the optical depth as it goes to 0: at tau = 1e-8 the path
    tracer scatters once in 1e8 samples and returned 0. Where the medium has closed-form
    optical depth, transmittances are exact instead of tracked.
    """

    def __init__(self, *, max_events: int = 4096, shadow_max_events: int = 1024,
                 profile_cells: int = 32, defensive: float = 0.1):
        super().__init__(1, rr_depth=10**6, max_events=max_events,
                         shadow_max_events=shadow_max_events, profile_cells=profile_cells,
                         defensive=defensive)

    def check(self, scene):
        if scene.medium is None:
            raise TypeError("SingleScatteringMC needs a medium in the scene.")

    def _shadow(self, scene, x, wi, dist, seed):
        return self._shadow_exact(scene, x, wi, dist, seed)

    def radiance(self, scene, origin, direction, key, prepared):
        medium = scene.medium
        seed = seed_from_key(key)
        t_surf = surface_distance(scene, origin, direction)
        t0, t1 = medium.segment(origin, direction, jnp.minimum(t_surf, _BIG))
        inside = t1 > t0
        L = self._forced_estimate(scene, origin, direction, t0, t1, seed, medium.emits)
        if scene.environment is not None or scene.surface is not None:
            T_end = jnp.where(inside, self._transmittance(
                scene, origin, direction, t1, _pcg(seed ^ jnp.uint32(0xB5297A4D)),
                self.max_events), 1.0)
            hit = jnp.isfinite(t_surf)
            if scene.environment is not None:
                L = L + jnp.where(hit, 0.0, T_end * scene.spectrum(scene.environment.radiance))
            if scene.surface is not None and scene.delta_lights:
                xh = origin + jnp.where(hit, t_surf, 0.0) * direction
                Ls = self._nee_surface(scene, xh, T_end, _pcg(seed ^ jnp.uint32(0x1B873593)),
                                       origin)
                L = L + jnp.where(hit, Ls, 0.0)
        return L

