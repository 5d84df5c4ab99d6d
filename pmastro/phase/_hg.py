"""Henyey-Greenstein phase functions: single and double (two-lobe) HG."""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp

from .._checks import as_float_array, check_closed_range, check_open_range
from .._types import Scalar
from ._base import AbstractPhaseFunction
from ._isotropic import _as_float

_INV_4PI = 1.0 / (4.0 * jnp.pi)


def _hg_eval(g, mu):
    """HG density [1/sr]; written to stay accurate as |g| -> 1 and gradient-safe at g = 0."""
    # 1 + g^2 - 2 g mu, as a sum of non-negative terms (no cancellation near the peak).
    a = jnp.where(g >= 0, (1.0 - g) ** 2 + 2.0 * g * (1.0 - mu),
                  (1.0 + g) ** 2 - 2.0 * g * (1.0 + mu))
    return _INV_4PI * (1.0 - g) * (1.0 + g) / (a * jnp.sqrt(a))


def _hg_sample(g, u):
    """Exact inverse CDF of HG, with no division by g.

    With ``s = 2u - 1`` the textbook inverse ``mu = (1 + g^2 - ((1 - g^2) / (1 + g s))^2) / (2g)``
    equals ``mu = [s + g (s^2 + 3)/2 + g^2 s + g^3 (s^2 - 1)/2] / (1 + g s)^2`` (expand and divide
    by g). That polynomial form still loses everything to cancellation when ``1 + g s`` is small
    (|g| -> 1, float32 errors ~1e-3 at g = 0.99), so we evaluate the same root through the
    factorisations

        1 - mu = 2 (1 - g)^2 (1 - u) (1 + g u) / (1 + g s)^2
        1 + mu = 2 (1 + g)^2 u (1 - g (1 - u)) / (1 + g s)^2

    using the form whose result is <= 1, and write every linear factor as a sum of non-negative
    terms (e.g. ``1 + g s = (1 - g) + 2 g u`` for g >= 0). Each factor is then accurate to a few
    ulp, for all g in (-1, 1) and u in [0, 1]; both ``where`` branches are the same polynomial in
    g, so gradients are exact, also at g = 0.
    """
    pos = g >= 0
    d = jnp.where(pos, (1.0 - g) + 2.0 * g * u, (1.0 + g) - 2.0 * g * (1.0 - u))  # 1 + g s
    e_fwd = jnp.where(pos, 1.0 + g * u, (1.0 + g) - g * (1.0 - u))  # 1 + g u
    e_bwd = jnp.where(pos, (1.0 - g) + g * u, 1.0 - g * (1.0 - u))  # 1 - g (1 - u)
    one_minus = 2.0 * (1.0 - g) ** 2 * (1.0 - u) * e_fwd / d**2
    one_plus = 2.0 * (1.0 + g) ** 2 * u * e_bwd / d**2
    mu = jnp.where(one_minus <= one_plus, 1.0 - one_minus, one_plus - 1.0)
    return jnp.clip(mu, -1.0, 1.0)


@partial(jax.custom_jvp, nondiff_argnums=(1,))
def _hg_legendre(g, n: int):
    """Legendre moments ``chi_l = g^l``, l = 0..n-1, as a cumulative product
    (``jnp.power(g, 0)`` has a NaN gradient at g = 0)."""
    ones = jnp.ones((1,), dtype=jnp.result_type(g))
    return jnp.cumprod(jnp.concatenate([ones, jnp.broadcast_to(g, (max(n - 1, 0),))]))[:n]


@_hg_legendre.defjvp
def _hg_legendre_jvp(n, primals, tangents):
    # d chi_l / dg = l g^(l-1) = l chi_{l-1}: elementwise, so reverse mode is one product instead
    # of the transpose of a 257-term cumulative product (the 40-layer gradient at nstr 8:
    # compile 56 -> 33 s, run 8.7e-2 -> 7.7e-2 s; benchmarks/scripts/pp_ab.py)
    (g,), (dg,) = primals, tangents
    chi = _hg_legendre(g, n)
    prev = jnp.concatenate([jnp.zeros((1,), chi.dtype), chi[:-1]])[:n]
    return chi, jnp.arange(n, dtype=chi.dtype) * prev * dg


def _check_g(name: str, g):
    g = as_float_array(name, g, ndim=0)
    return check_open_range(name, g, -1.0, 1.0)


class HenyeyGreenstein(AbstractPhaseFunction):
    """Henyey-Greenstein (1941): ``p = (1/4pi) (1 - g^2) / (1 + g^2 - 2 g mu)^(3/2)``.

    ``g`` in the open interval (-1, 1) is the mean cosine (g > 0: forward scattering); Legendre
    moments ``chi_l = g^l``. Sampling is the exact inverse CDF, stable from g = 0 to |g| -> 1
    (see :func:`_hg_sample`); eval and sampling have finite gradients w.r.t. ``g`` everywhere in
    the open interval.
    """

    g: Scalar

    def __init__(self, g):
        self.g = _check_g("HenyeyGreenstein.g", g)

    def eval(self, cos_theta):
        return _hg_eval(self.g, _as_float(cos_theta))

    def sample_cos_theta(self, u):
        return _hg_sample(self.g, _as_float(u))

    def legendre(self, n: int):
        return _hg_legendre(self.g, n)


def _split_uniform(u, w):
    """One uniform u to (u < w, u / w, (u - w) / (1 - w)), each rescaled value clipped to [0, 1].

    Double ``where`` guards so that w = 0 or w = 1 gives finite values and gradients.
    """
    lo = u < w
    w_safe = jnp.where(w > 0, w, 1.0)
    rest = 1.0 - w
    rest_safe = jnp.where(rest > 0, rest, 1.0)
    u1 = jnp.where(w > 0, u / w_safe, 0.0)
    u2 = jnp.where(rest > 0, (u - w) / rest_safe, 0.0)
    return lo, jnp.clip(u1, 0.0, 1.0), jnp.clip(u2, 0.0, 1.0)


class DoubleHG(AbstractPhaseFunction):
    """Two-lobe HG, ``w HG(g1) + (1 - w) HG(g2)``: the usual stand-in for Mie-like aerosols.

    ``g1``, ``g2`` in (-1, 1), ``w`` in [0, 1]. Sampling uses a single uniform: ``u < w`` picks
    the first lobe with ``u / w``, otherwise the second with ``(u - w) / (1 - w)`` (exact, and
    cheaper in random numbers than a separate lobe choice).
    """

    g1: Scalar
    g2: Scalar
    w: Scalar

    def __init__(self, g1, g2, w):
        self.g1 = _check_g("DoubleHG.g1", g1)
        self.g2 = _check_g("DoubleHG.g2", g2)
        w = as_float_array("DoubleHG.w", w, ndim=0)
        self.w = check_closed_range("DoubleHG.w", w, 0.0, 1.0)

    def eval(self, cos_theta):
        mu = _as_float(cos_theta)
        return self.w * _hg_eval(self.g1, mu) + (1.0 - self.w) * _hg_eval(self.g2, mu)

    def sample_cos_theta(self, u):
        lo, u1, u2 = _split_uniform(_as_float(u), self.w)
        return jnp.where(lo, _hg_sample(self.g1, u1), _hg_sample(self.g2, u2))

    def legendre(self, n: int):
        return self.w * _hg_legendre(self.g1, n) + (1.0 - self.w) * _hg_legendre(self.g2, n)
