"""Helpers of the plane-parallel solver: quadrature, Legendre functions, safe exponentials.

All functions are plain ``jnp`` (or NumPy for the static quadrature), differentiable, and written
so that neither the values nor the gradients overflow or divide by zero at the limits that occur
in practice (optically thick layers, coincident cosines, grazing directions).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np


def double_gauss(n_half: int) -> tuple[np.ndarray, np.ndarray]:
    """Gauss-Legendre nodes and weights on (0, 1): ``n_half`` nodes per hemisphere (DISORT's
    double-Gauss quadrature). The weights sum to 1, so ``2 pi sum w mu I`` is a hemispheric flux."""
    x, w = np.polynomial.legendre.leggauss(n_half)
    mu = 0.5 * (x + 1.0)
    order = np.argsort(mu)
    return mu[order], 0.5 * w[order]


def safe_sqrt(x):
    """sqrt(max(x, 0)) with a zero (not infinite) gradient at x <= 0 (double ``where``)."""
    ok = x > 0
    return jnp.where(ok, jnp.sqrt(jnp.where(ok, x, 1.0)), 0.0)


def assoc_legendre(mu, n_l: int, n_m: int):
    """Normalised associated Legendre functions ``Lambda_l^m(mu) = sqrt((l-m)!/(l+m)!) P_l^m(mu)``.

    Returns shape ``(n_m, n_l) + mu.shape``, zero for l < m. ``Lambda_l^0 = P_l``. The
    Condon-Shortley sign is dropped (only products at equal m occur). Upward recurrence in l for
    all m at once (a ``lax.scan``: compile time independent of n_l), stable for all |mu| <= 1.
    """
    mu = jnp.asarray(mu)
    s = safe_sqrt(1.0 - mu * mu)
    ms = np.arange(n_m, dtype=float)
    shape = (n_m,) + (1,) * mu.ndim
    # Lambda_m^m = prod_{j=1..m} sqrt((2j-1)/(2j)) * s^m
    fac = np.concatenate([[1.0], np.cumprod(np.sqrt((2.0 * ms[1:] - 1.0) / (2.0 * ms[1:])))])
    s_pow = jnp.exp(ms.reshape(shape) * jnp.log(jnp.where(s > 0, s, 1.0))[None])
    s_pow = jnp.where((s > 0)[None] | (ms == 0).reshape(shape), s_pow, 0.0)
    diag = s_pow * fac.reshape(shape)  # (M, ...)
    sub = np.sqrt(2.0 * ms + 1.0).reshape(shape) * mu[None] * diag  # Lambda_{m+1}^m
    ls = np.arange(n_l, dtype=float)[:, None]
    valid = ls >= ms[None, :] + 2
    den = np.sqrt(np.where(valid, ls * ls - ms * ms, 1.0))
    a = np.where(valid, (2.0 * ls - 1.0) / den, 0.0)
    b = np.where(valid, np.sqrt(np.where(valid, (ls - 1.0) ** 2 - ms * ms, 0.0)) / den, 0.0)
    is_diag = ls == ms[None, :]
    is_sub = ls == ms[None, :] + 1
    dt = jnp.result_type(mu, float)

    def step(carry, xs):
        prev1, prev2 = carry
        al, bl, dl, sl = xs
        r = lambda v: v.reshape(shape)
        cur = r(al) * mu[None] * prev1 - r(bl) * prev2
        cur = jnp.where(r(dl), diag, jnp.where(r(sl), sub, cur))
        return (cur, prev1), cur

    zero = jnp.zeros_like(diag)
    xs = (jnp.asarray(a, dt), jnp.asarray(b, dt), jnp.asarray(is_diag), jnp.asarray(is_sub))
    _, out = jax.lax.scan(step, (zero, zero), xs)  # (n_l, M, ...)
    return jnp.moveaxis(out, 0, 1)


def legendre(x, n_l: int):
    """Legendre polynomials ``P_l(x)``, l = 0..n_l-1: shape ``(n_l,) + x.shape`` (lax.scan)."""
    x = jnp.asarray(x)
    dt = jnp.result_type(x, float)
    ls = jnp.arange(2, max(n_l, 2), dtype=dt)

    def step(carry, l):
        p1, p0 = carry  # P_{l-1}, P_{l-2}
        p = ((2.0 * l - 1.0) * x * p1 - (l - 1.0) * p0) / l
        return (p, p1), p

    one = jnp.ones_like(x, dtype=dt)
    _, rest = jax.lax.scan(step, (x.astype(dt), one), ls)
    return jnp.concatenate([one[None], x.astype(dt)[None], rest], axis=0)[:n_l]


def phi1(x):
    """``(1 - exp(-x)) / x`` for x >= 0, = 1 at 0, smooth (series below 1e-4)."""
    small = x < 1e-4
    xs = jnp.where(small, 1.0, x)
    return jnp.where(small, 1.0 - 0.5 * x + x * x / 6.0, -jnp.expm1(-xs) / xs)


def exp_diff_ratio(a, b):
    """``(exp(-a) - exp(-b)) / (b - a)`` for a, b >= 0, including the limit a = b.

    Symmetric in (a, b); evaluated as ``exp(-min) * phi1(|b - a|)`` so it never overflows.
    """
    lo = jnp.minimum(a, b)
    return jnp.exp(-lo) * phi1(jnp.abs(b - a))


def xi_ims(mu1, mu2, tau):
    """DISORT's Xi function of the IMS correction (STWL eq. 72, ``c_xi_func``), stably.

    ``((tau x - 1) e^{-tau/mu2} + e^{-tau/mu1}) / (x^2 mu1 mu2)``, ``x = 1/mu1 - 1/mu2``, with
    limit ``tau^2 e^{-tau/mu1} / (2 mu1 mu2)`` at x = 0. Written as
    ``tau^2 / (mu1 mu2) * e^{-tau/max-decay} * psi(y)`` with ``psi(y) = (e^{-y} - 1 + y)/y^2``.
    """
    x = 1.0 / mu1 - 1.0 / mu2
    y = tau * x
    small = jnp.abs(y) < 1e-3
    ys = jnp.where(small, 1.0, y)
    # y >= 0: e^{-tau/mu2} (e^{-y} - 1 + y) / y^2 ; y < 0: e^{-tau/mu1} (1 + (y - 1) e^{y}) / y^2
    pos = ys >= 0
    yp = jnp.where(pos, ys, 1.0)
    yn = jnp.where(pos, -1.0, ys)
    big_pos = jnp.exp(-tau / mu2) * (jnp.expm1(-yp) + yp) / (yp * yp)
    big_neg = jnp.exp(-tau / mu1) * (1.0 + (yn - 1.0) * jnp.exp(yn)) / (yn * yn)
    series = jnp.exp(-tau / mu2) * (0.5 - y / 6.0 + y * y / 24.0)
    psi = jnp.where(small, series, jnp.where(pos, big_pos, big_neg))
    return tau * tau / (mu1 * mu2) * psi
