"""Null-collision tracking: delta (Woodcock), ratio and residual ratio tracking, free flights.

All trackers walk the piecewise-constant majorant that the medium provides
(``medium.majorant_at``: a coarse DDA for grids, one piece per segment for analytic fields), so
empty space costs a boundary crossing and no density lookup. Tentative collisions are spaced by
``-ln(u) / majorant``; the majorant bounds sigma_t (not sigma_s: the source notes' slip).

Distances depend only on the key and the majorant (which carries no gradient), so gradients
flow through the weights: ratio and residual ratio tracking give unbiased gradients of the
transmittance with respect to the medium's parameters; delta tracking is a binary estimator
whose pathwise gradient is zero (use ratio tracking to differentiate).

``loop="while"`` runs until every path has left the medium (forward mode only, fastest);
``loop="scan"`` runs exactly ``max_events`` masked iterations and supports reverse mode.
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._rng import seed_from_key, uniform
from ._base import AbstractTransmittanceEstimator, Transmittance


class _State(NamedTuple):
    t: jnp.ndarray
    piece_end: jnp.ndarray
    mu: jnp.ndarray  # scalar sampling majorant of the current piece
    ctrl: jnp.ndarray  # control extinction of the piece (residual tracking), per wavelength
    w: jnp.ndarray  # weight (ratio), survival indicator (delta), per wavelength
    tau_c: jnp.ndarray  # integral of the control extinction so far
    i: jnp.ndarray  # iteration counter = RNG counter
    lookups: jnp.ndarray
    done: jnp.ndarray
    t_hit: jnp.ndarray  # free-flight collision distance


def _piece(medium, origin, direction, t, t1, mode, channel, fixed=None):
    if fixed is None:
        maj, mino, t_next = medium.majorant_at(origin, direction, t, t1)
    else:  # one user-given majorant for the whole ray, no control
        maj, mino, t_next = fixed, jnp.zeros_like(fixed), t1
    maj, mino, t_next = jax.tree_util.tree_map(jax.lax.stop_gradient, (maj, mino, t_next))
    n = medium.n_wavelengths
    maj = maj * jnp.ones((n,), origin.dtype)
    mino = jnp.minimum(mino * jnp.ones((n,), origin.dtype), maj)
    if mode == "residual":
        # control = minorant: the residual is >= 0, so every weight factor lies in [0, 1]
        # (a midpoint control gives factors in [0, 2], whose product's variance grows like
        # exp(mu_r L / 3): measured 80x worse on the nebula-shell grid)
        ctrl = mino
        mu = jnp.max(maj - mino)
    elif mode == "freeflight":
        ctrl = jnp.zeros_like(maj)
        mu = maj[channel]
    else:
        ctrl = jnp.zeros_like(maj)
        mu = jnp.max(maj)
    return jnp.minimum(t_next, t1), mu, ctrl


def track(medium, origin, direction, t_max, key, *, mode: str, max_events: int, loop: str,
          channel: int = 0, majorant=None, seed=None):
    """Run one tracking walk; returns the final state (see the estimators for its meaning)."""
    dtype = origin.dtype
    t_max = jnp.asarray(t_max, dtype)
    t0, t1 = medium.segment(origin, direction, t_max)
    seed = seed_from_key(key) if seed is None else seed
    n = medium.n_wavelengths
    fixed = None if majorant is None else jnp.asarray(majorant, dtype)
    end0, mu0, ctrl0 = _piece(medium, origin, direction, t0, t1, mode, channel, fixed)
    init = _State(
        t=t0, piece_end=end0, mu=mu0, ctrl=ctrl0, w=jnp.ones((n,), dtype),
        tau_c=jnp.zeros((n,), dtype), i=jnp.uint32(0), lookups=jnp.int32(0),
        done=t1 <= t0, t_hit=jnp.asarray(jnp.inf, dtype),
    )

    def body(s: _State) -> _State:
        u1 = uniform(seed, s.i * jnp.uint32(2), dtype)
        u2 = uniform(seed, s.i * jnp.uint32(2) + jnp.uint32(1), dtype)
        has_mu = s.mu > 0
        dt = -jnp.log(u1) / jnp.where(has_mu, s.mu, 1.0)
        t_c = jnp.where(has_mu, s.t + dt, jnp.inf)
        crosses = t_c >= s.piece_end
        t_new = jnp.where(crosses, s.piece_end, t_c)
        tau_c = s.tau_c + s.ctrl * (t_new - s.t)
        # one density lookup at the tentative collision (evaluated on both branches: under
        # vmap a cond is a select anyway; it only counts when it is a real candidate)
        sigma = medium.sigma_t(origin + jnp.where(crosses, s.t, t_c) * direction)
        sigma = sigma * jnp.ones((n,), dtype)
        mu_safe = jnp.where(has_mu, s.mu, 1.0)
        hit = jnp.array(False)
        if mode == "delta":
            survive = (u2 * s.mu >= sigma).astype(dtype)
            w = jnp.where(crosses, s.w, s.w * survive)
        elif mode == "ratio":
            w = jnp.where(crosses, s.w, s.w * (1.0 - sigma / mu_safe))
        elif mode == "residual":
            w = jnp.where(crosses, s.w, s.w * (1.0 - (sigma - s.ctrl) / mu_safe))
        else:  # freeflight on one channel
            hit = (~crosses) & (u2 * s.mu < sigma[channel])
            w = s.w
        lookups = s.lookups + jnp.where(crosses, 0, 1).astype(jnp.int32)
        at_end = crosses & (s.piece_end >= t1)
        end_n, mu_n, ctrl_n = _piece(medium, origin, direction, s.piece_end, t1, mode, channel,
                                     fixed)
        done = at_end | hit
        if mode == "delta":
            done = done | jnp.all(w == 0)
        return _State(
            t=t_new,
            piece_end=jnp.where(crosses, end_n, s.piece_end),
            mu=jnp.where(crosses, mu_n, s.mu),
            ctrl=jnp.where(crosses, ctrl_n, s.ctrl),
            w=w, tau_c=tau_c, i=s.i + jnp.uint32(1), lookups=lookups, done=done,
            t_hit=jnp.where(hit, t_c, s.t_hit),
        )

    if loop == "while":
        return jax.lax.while_loop(lambda s: (~s.done) & (s.i < max_events), body, init)

    def step(s, _):
        new = body(s)
        keep = s.done
        return jax.tree_util.tree_map(lambda a, b: jnp.where(keep, a, b), s, new), None

    out, _ = jax.lax.scan(step, init, None, length=max_events)
    return out


def _check_args(owner, max_events, loop):
    if not isinstance(max_events, (int, np.integer)) or max_events < 1:
        raise ValueError(f"{owner}.max_events={max_events!r} must be an integer >= 1.")
    if loop not in ("while", "scan"):
        raise ValueError(f"{owner}.loop={loop!r} must be 'while' or 'scan'.")
    return int(max_events), loop


class _Tracker(AbstractTransmittanceEstimator):
    """``majorant``: optional constant majorant [1/m] (scalar or per wavelength) used instead of
    the medium's piecewise bounds; it must bound sigma_t on the whole ray (for delta tracking an
    invalid bound biases the estimate; ratio tracking stays unbiased but may return negative
    weights). ``max_events`` caps the loop (``truncated`` reports hitting it)."""

    max_events: int = eqx.field(static=True)
    loop: str = eqx.field(static=True)
    majorant: jnp.ndarray | None

    _mode = ""

    def __init__(self, max_events: int = 1024, loop: str = "while", *, majorant=None):
        self.max_events, self.loop = _check_args(type(self).__name__, max_events, loop)
        if majorant is not None:
            from .._checks import as_float_array, check_positive

            name = f"{type(self).__name__}.majorant"
            majorant = check_positive(name, as_float_array(name, majorant, ndim=(0, 1)))
        self.majorant = majorant

    def __call__(self, medium, origin, direction, t_max, key=None) -> Transmittance:
        if key is None:
            raise TypeError(f"{type(self).__name__} is a Monte Carlo estimator: pass key=.")
        s = track(medium, origin, direction, t_max, key, mode=self._mode,
                  max_events=self.max_events, loop=self.loop, majorant=self.majorant)
        T = s.w * jnp.exp(-s.tau_c) if self._mode == "residual" else s.w
        return Transmittance(T, ~s.done, s.lookups)


class DeltaTracking(_Tracker):
    """Woodcock tracking as a transmittance estimator: 1 if the walk escapes, else 0.

    Unbiased; binary (variance T(1-T)); stops at the first real collision. Its pathwise gradient
    is zero: differentiate with RatioTracking instead.
    """

    _mode = "delta"


class RatioTracking(_Tracker):
    """Ratio tracking (Cramer 1978; Novak et al. 2014): the weight is multiplied by
    ``1 - sigma_t/majorant`` at every tentative collision. Unbiased, with unbiased gradients."""

    _mode = "ratio"


class ResidualRatioTracking(_Tracker):
    """Residual ratio tracking (Novak, Selle & Jarosz 2014, "Residual ratio tracking for
    estimating attenuation in participating media", ACM TOG 33(6)).

    Per majorant piece the control extinction is the medium's minorant there; its optical depth
    is integrated analytically and ratio tracking estimates the residual ``sigma_t - minorant``
    with majorant ``majorant - minorant``. Homogeneous pieces cost no lookups at all.
    """

    _mode = "residual"


class FreeFlight(NamedTuple):
    t: jnp.ndarray  # collision distance (inf if the ray left the medium)
    collided: jnp.ndarray
    truncated: jnp.ndarray
    lookups: jnp.ndarray


def sample_free_flight(medium, origin, direction, t_max, key, *, channel: int = 0,
                       max_events: int = 1024, loop: str = "while") -> FreeFlight:
    """Sample the collision distance ``d`` with ``integral_0^d sigma_t = -ln(1 - xi)`` by delta
    tracking on wavelength ``channel``; ``collided`` is False when the ray leaves the medium
    (or reaches ``t_max``) first, which happens with probability T(t_max)."""
    max_events, loop = _check_args("sample_free_flight", max_events, loop)
    n = medium.n_wavelengths
    if not 0 <= channel < n:
        raise ValueError(f"sample_free_flight: channel={channel} must lie in [0, {n}).")
    s = track(medium, origin, direction, t_max, key, mode="freeflight", max_events=max_events,
              loop=loop, channel=channel)
    collided = jnp.isfinite(s.t_hit)
    return FreeFlight(s.t_hit, collided, ~s.done, s.lookups)
