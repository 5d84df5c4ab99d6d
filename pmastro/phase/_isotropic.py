"""Isotropic scattering."""

from __future__ import annotations

import jax.numpy as jnp

from ._base import AbstractPhaseFunction


def _as_float(x):
    x = jnp.asarray(x)
    return x if jnp.issubdtype(x.dtype, jnp.floating) else x.astype(jnp.result_type(float))


class Isotropic(AbstractPhaseFunction):
    """p = 1 / (4 pi): every direction equally likely. Legendre moments ``[1, 0, 0, ...]``."""

    def __init__(self):
        pass

    def eval(self, cos_theta):
        mu = _as_float(cos_theta)
        return jnp.full_like(mu, 1.0 / (4.0 * jnp.pi))

    def sample_cos_theta(self, u):
        u = _as_float(u)
        return jnp.clip(2.0 * u - 1.0, -1.0, 1.0)

    def legendre(self, n: int):
        return jnp.zeros(n, dtype=jnp.result_type(float)).at[:1].set(1.0)
