"""The phase-function interface."""

from __future__ import annotations

import abc

import equinox as eqx
import jax
import jax.numpy as jnp

from ..geometry import direction_from_cos


class AbstractPhaseFunction(eqx.Module):
    """A probability density on the sphere of scattered directions [1/sr].

    ``cos_theta`` is the cosine between the propagation directions before and after scattering
    (``cos_theta = 1``: no deflection). Every phase function integrates to 1 over 4 pi sr and is
    rotationally symmetric about the incident direction.
    """

    @abc.abstractmethod
    def eval(self, cos_theta):
        """Phase function value p(cos_theta) [1/sr]."""

    @abc.abstractmethod
    def sample_cos_theta(self, u):
        """Exact inverse CDF: ``cos_theta`` distributed as ``2 pi p(cos_theta)`` for u ~ U[0, 1)."""

    @abc.abstractmethod
    def legendre(self, n: int):
        """Legendre moments ``chi_l``, l = 0..n-1, with p = (1/4pi) sum (2l+1) chi_l P_l(cos).

        ``chi_0 = 1`` and ``chi_1`` is the mean cosine.
        """

    def pdf(self, cos_theta):
        """Density [1/sr] of the direction returned by :meth:`sample` (= :meth:`eval`)."""
        return self.eval(cos_theta)

    @property
    def mean_cosine(self):
        return self.legendre(2)[1]

    def sample(self, key, direction):
        """Sample a scattered propagation direction for incident ``direction`` (unit, (3,)).

        Returns ``(new_direction, pdf)``.
        """
        k1, k2 = jax.random.split(key)
        u = jax.random.uniform(k1, dtype=direction.dtype)
        phi = 2.0 * jnp.pi * jax.random.uniform(k2, dtype=direction.dtype)
        mu = self.sample_cos_theta(u)
        return direction_from_cos(direction, mu, phi), self.pdf(mu)
