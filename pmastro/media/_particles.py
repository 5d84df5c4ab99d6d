from __future__ import annotations

import jax
import jax.numpy as jnp

from .._checks import as_float_array, check_bounds, check_finite, check_nonnegative, check_positive
from ..optics import Species
from ._base import AbstractDensityMedium, inside_box
from ._species import species_tuple


def erf_difference(a, b):
    """``erf(b) - erf(a)`` without cancellation when both lie far in the same tail."""
    both_pos = (a > 0) & (b > 0)
    both_neg = (a < 0) & (b < 0)
    # erfc(a) - erfc(b) = erf(b) - erf(a); for negative arguments use the mirror image
    pos = jax.scipy.special.erfc(a) - jax.scipy.special.erfc(b)
    neg = jax.scipy.special.erfc(-b) - jax.scipy.special.erfc(-a)
    mid = jax.scipy.special.erf(b) - jax.scipy.special.erf(a)
    return jnp.where(both_pos, pos, jnp.where(both_neg, neg, mid))


class Particles(AbstractDensityMedium):
    """A point set of isotropic Gaussian kernels.

    ``density(x) = sum_i weight_i * N(x; position_i, width_i^2 I)`` with normalised 3-D Gaussians,
    so ``weight_i`` is the amount (e.g. number of particles, or mass / species unit) carried by
    kernel ``i`` and ``integral density dV = sum weight_i`` (up to the truncation at ``bounds``).
    The density is zero outside ``bounds`` (default: the kernels' box widened by
    ``truncation`` widths, 8 by default, where a kernel has fallen to e^-32 of its peak).
    Optical depth along a ray is exact (a sum of erf differences).
    """

    positions: jnp.ndarray
    widths: jnp.ndarray
    weights: jnp.ndarray
    box: jnp.ndarray
    species: tuple[Species, ...]

    has_exact_optical_depth = True

    def __init__(self, positions, widths, weights, sigma_t=None, albedo=None, phase=None, *,
                 emission=None, species=None, bounds=None, truncation: float = 8.0):
        pos = check_finite("Particles.positions", as_float_array("Particles.positions", positions))
        if pos.ndim != 2 or pos.shape[1] != 3:
            raise ValueError(f"Particles.positions must have shape (n, 3), got {tuple(pos.shape)}.")
        n = pos.shape[0]
        w = as_float_array("Particles.widths", widths, ndim=(0, 1))
        w = check_positive("Particles.widths", jnp.broadcast_to(w, (n,)))
        m = as_float_array("Particles.weights", weights, ndim=(0, 1))
        m = check_nonnegative("Particles.weights", jnp.broadcast_to(m, (n,)))
        self.positions, self.widths, self.weights = pos, w, m
        self.species = species_tuple("Particles", species, sigma_t, albedo, phase, emission)
        if len(self.species) != 1:
            raise ValueError("Particles holds one species; combine several with media.Sum.")
        if bounds is None:
            pad = truncation * w[:, None]
            bounds = jnp.stack([jnp.min(pos - pad, axis=0), jnp.max(pos + pad, axis=0)])
        self.box = check_bounds("Particles.bounds", bounds)

    @property
    def bounds(self):
        return self.box

    def _norm(self):
        return self.weights * (2.0 * jnp.pi * self.widths**2) ** -1.5

    def densities(self, x):
        r2 = jnp.sum((x[None, :] - self.positions) ** 2, axis=1)
        d = jnp.sum(self._norm() * jnp.exp(-0.5 * r2 / self.widths**2))
        inside = inside_box(x, self.box)
        return jnp.where(inside, d, 0.0)[None]

    def _along(self, origin, direction):
        rel = self.positions - origin[None, :]
        tc = rel @ direction  # closest approach of each kernel
        perp = rel - tc[:, None] * direction[None, :]
        b2 = jnp.sum(perp**2, axis=1)
        return tc, b2

    def piece_length(self):
        # each piece's bound costs one pass over the kernels, like a lookup
        return 2.0 * jnp.median(self.widths)

    def density_range(self, origin, direction, t0, t1):
        tc, b2 = self._along(origin, direction)
        s2 = self.widths**2
        t_star = jnp.clip(tc, t0, t1)
        peak = self._norm() * jnp.exp(-0.5 * (b2 + (t_star - tc) ** 2) / s2)
        far = jnp.maximum(jnp.abs(t0 - tc), jnp.abs(t1 - tc))
        low = self._norm() * jnp.exp(-0.5 * (b2 + far**2) / s2)
        return jnp.sum(peak)[None], jnp.sum(low)[None]

    def column_density(self, origin, direction, t0, t1):
        """Exact integral of the density over ``[t0, t1]`` (clipped to the bounds)."""
        s0, s1 = self.segment(origin, direction, t1)
        a_t, b_t = jnp.maximum(t0, s0), s1
        tc, b2 = self._along(origin, direction)
        s = self.widths
        k = 1.0 / (jnp.sqrt(2.0) * s)
        line = self.weights * jnp.exp(-0.5 * b2 / s**2) / (2.0 * jnp.pi * s**2)
        # int exp(-(t - tc)^2 / 2 s^2) dt = s sqrt(pi/2) [erf]; combined with the 3-D norm
        seg = 0.5 * erf_difference((a_t - tc) * k, (b_t - tc) * k)
        col = jnp.sum(line * seg)
        return jnp.where(b_t > a_t, col, 0.0)

    def optical_depth(self, origin, direction, t0, t1):
        return self.column_density(origin, direction, t0, t1) * self._xs()[0]
