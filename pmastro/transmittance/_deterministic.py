from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._base import AbstractDeterministicEstimator


class Exact(AbstractDeterministicEstimator):
    """Closed-form optical depth, for media that have one (Homogeneous, Particles,
    LayeredAtmosphere, and Sums of them). Exact to rounding for every optical depth; use
    :meth:`optical_depth` (or ``log T = -tau``) where ``exp(-tau)`` underflows (tau > ~700 in
    float64, > ~87 in float32)."""

    def optical_depth(self, medium, origin, direction, t_max):
        if not medium.has_exact_optical_depth:
            raise TypeError(
                f"Exact transmittance needs a closed-form optical depth; {type(medium).__name__} "
                "has none. Use GaussLegendre or RayMarching."
            )
        t0, t1 = medium.segment(origin, direction, t_max)
        return medium.optical_depth(origin, direction, t0, t1), 0


def _check_n(owner, n):
    if not isinstance(n, (int, np.integer)) or n < 1:
        raise ValueError(f"{owner}={n!r} must be an integer >= 1.")
    return int(n)


class GaussLegendre(AbstractDeterministicEstimator):
    """Gauss-Legendre quadrature of sigma_t with ``num_nodes`` nodes over the medium segment.

    Spectral (exponential) convergence for smooth fields; only algebraic where sigma_t has
    kinks (a trilinear grid) or jumps (layer boundaries).
    """

    num_nodes: int = eqx.field(static=True)

    def __init__(self, num_nodes: int = 32):
        self.num_nodes = _check_n("GaussLegendre.num_nodes", num_nodes)

    def optical_depth(self, medium, origin, direction, t_max):
        x, w = np.polynomial.legendre.leggauss(self.num_nodes)
        x = jnp.asarray(x, origin.dtype)
        w = jnp.asarray(w, origin.dtype)
        t0, t1 = medium.segment(origin, direction, t_max)
        half = 0.5 * (t1 - t0)
        ts = t0 + half * (x + 1.0)
        sig = jax.vmap(lambda t: medium.sigma_t(origin + t * direction))(ts)
        return half * jnp.sum(w[:, None] * sig, axis=0), self.num_nodes


class RayMarching(AbstractDeterministicEstimator):
    """Fixed-step marching (midpoint rule) over the medium segment.

    Biased; error O(num_steps**-2) for smooth fields. With ``jitter=True`` the step offsets are
    shifted by one uniform per ray (needs ``key``): the optical depth becomes unbiased, the
    transmittance is still biased (Jensen), and the error becomes noise.
    """

    num_steps: int = eqx.field(static=True)
    jitter: bool = eqx.field(static=True)

    def __init__(self, num_steps: int = 64, jitter: bool = False):
        self.num_steps = _check_n("RayMarching.num_steps", num_steps)
        self.jitter = bool(jitter)

    def optical_depth(self, medium, origin, direction, t_max, key=None):
        t0, t1 = medium.segment(origin, direction, t_max)
        dt = (t1 - t0) / self.num_steps
        off = jnp.asarray(0.5, origin.dtype)
        if self.jitter:
            if key is None:
                raise TypeError("RayMarching(jitter=True) needs a key.")
            off = jax.random.uniform(key, dtype=origin.dtype)
        ts = t0 + (jnp.arange(self.num_steps, dtype=origin.dtype) + off) * dt
        sig = jax.vmap(lambda t: medium.sigma_t(origin + t * direction))(ts)
        return dt * jnp.sum(sig, axis=0), self.num_steps

    def __call__(self, medium, origin, direction, t_max, key=None):
        from ._base import Transmittance

        tau, n = self.optical_depth(medium, origin, direction, jnp.asarray(t_max, origin.dtype),
                                    key)
        return Transmittance(jnp.exp(-tau), jnp.array(False), jnp.asarray(n, jnp.int32))
