"""Rayleigh scattering with molecular depolarisation."""

from __future__ import annotations

import jax.numpy as jnp

from .._checks import as_float_array, check_half_open_range
from .._types import Scalar
from ._base import AbstractPhaseFunction
from ._isotropic import _as_float


def depolarization_from_king_factor(king_factor):
    """Depolarisation ratio rho = 6 (F - 1) / (7 F + 3) from the King factor F = (6+3rho)/(6-7rho).

    Plain ``jnp`` (no validation), differentiable.
    """
    f = _as_float(king_factor)
    return 6.0 * (f - 1.0) / (7.0 * f + 3.0)


class Rayleigh(AbstractPhaseFunction):
    """Rayleigh phase function of anisotropic molecules (Chandrasekhar 1960; Hansen & Travis 1974).

    ``p(mu) = 3 / (16 pi) [(1 + 3 gamma) + (1 - gamma) mu^2] / (1 + 2 gamma)``, with
    ``gamma = rho / (2 - rho)`` and ``rho`` the depolarisation ratio (``rho = 0``: the classical
    ``3 / (16 pi) (1 + mu^2)``). Legendre moments: ``chi_0 = 1``, ``chi_2 =
    (1 - gamma) / (10 (1 + 2 gamma))``, all others 0.

    Sampling is the exact inverse CDF: ``CDF(mu) = u`` is the depressed cubic
    ``mu^3 + p mu + q = 0`` with ``p = 3 (1 + 3 gamma) / (1 - gamma) > 0`` and
    ``q = -4 (1 + 2 gamma) (2u - 1) / (1 - gamma)``. Its single real root (Cardano, sign-symmetric
    form) is ``mu = -sign(q) (A - p / (3A))``, ``A = cbrt(|q|/2 + sqrt(q^2/4 + p^3/27))``. We
    evaluate the same root as ``mu = -q / (A^2 + p/3 + (p / (3A))^2)`` (from
    ``a - b = (a^3 - b^3) / (a^2 + ab + b^2)`` with ``a^3 - b^3 = |q|``), which has no
    cancellation near ``mu = 0`` and no sign function (a smooth gradient at ``u = 1/2``).
    """

    depolarization: Scalar  # rho in [0, 1)

    def __init__(self, depolarization=0.0):
        rho = as_float_array("Rayleigh.depolarization", depolarization, ndim=0)
        self.depolarization = check_half_open_range("Rayleigh.depolarization", rho, 0.0, 1.0)

    @classmethod
    def from_king_factor(cls, king_factor) -> Rayleigh:
        """Build from the King correction factor ``F >= 1``: ``rho = 6 (F - 1) / (7 F + 3)``."""
        f = as_float_array("Rayleigh.king_factor", king_factor, ndim=0)
        f = check_half_open_range("Rayleigh.king_factor", f, 1.0, float("inf"))
        return cls(depolarization_from_king_factor(f))

    @property
    def gamma(self):
        rho = self.depolarization
        return rho / (2.0 - rho)

    def eval(self, cos_theta):
        mu = _as_float(cos_theta)
        gam = self.gamma
        num = (1.0 + 3.0 * gam) + (1.0 - gam) * mu**2
        return (3.0 / (16.0 * jnp.pi)) * num / (1.0 + 2.0 * gam)

    def sample_cos_theta(self, u):
        u = _as_float(u)
        gam = self.gamma
        p = 3.0 * (1.0 + 3.0 * gam) / (1.0 - gam)
        q = -4.0 * (1.0 + 2.0 * gam) * (2.0 * u - 1.0) / (1.0 - gam)
        a = jnp.cbrt(0.5 * jnp.abs(q) + jnp.sqrt(0.25 * q**2 + p**3 / 27.0))  # >= sqrt(p/3) > 0
        b = p / (3.0 * a)
        mu = -q / (a**2 + p / 3.0 + b**2)
        return jnp.clip(mu, -1.0, 1.0)

    def legendre(self, n: int):
        gam = self.gamma
        chi = jnp.zeros(max(n, 3), dtype=jnp.result_type(gam)).at[0].set(1.0)
        chi = chi.at[2].set((1.0 - gam) / (10.0 * (1.0 + 2.0 * gam)))
        return chi[:n]
