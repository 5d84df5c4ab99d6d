"""Closed-form and quadrature references for the tests (NumPy, float64).

Quadrature over the sphere of directions: integrands that are azimuthally symmetric about an axis
depend on ``mu = cos(theta)`` only, and ``int_{4 pi} f dOmega = 2 pi int_{-1}^{1} f(mu) dmu``.
:func:`graded_gauss_legendre` is a composite Gauss-Legendre rule whose panels shrink
geometrically towards ``mu = -1`` and ``mu = +1``, so that sharply peaked integrands (HG with
``|g| = 0.99``: width ``(1 - |g|)^2 / (2|g|) ~ 5e-5`` in ``1 - |mu|``) are integrated to ~1e-13.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "graded_breakpoints",
    "graded_gauss_legendre",
    "sphere_integral",
    "bin_integrals",
    "legendre_moments",
    "hg_cdf",
    "hg_inverse_cdf_textbook",
    "hg_inverse_cdf_polynomial",
    "rayleigh_cdf",
    "bodhaine_eq30_tau",
    "hansen_travis_tau",
]


def graded_breakpoints(levels: int = 14, ratio: float = 10.0) -> np.ndarray:
    """Panel edges on [-1, 1]: ``-1, -1 + ratio^-levels, ..., -1 + 1/ratio, 0, ..., 1``."""
    x = ratio ** -np.arange(levels, 0, -1, dtype=float)  # ratio^-levels ... ratio^-1
    return np.concatenate([[-1.0], -1.0 + x, [0.0], (1.0 - x)[::-1], [1.0]])


def _composite(edges: np.ndarray, n: int):
    t, wt = np.polynomial.legendre.leggauss(n)
    a, b = edges[:-1, None], edges[1:, None]
    nodes = 0.5 * (b - a) * t[None, :] + 0.5 * (a + b)
    weights = 0.5 * (b - a) * wt[None, :]
    return nodes.ravel(), weights.ravel()


def graded_gauss_legendre(n: int = 32, levels: int = 14, ratio: float = 10.0):
    """Nodes and weights of the graded composite rule on [-1, 1] (``n`` nodes per panel)."""
    return _composite(graded_breakpoints(levels, ratio), n)


def _apply(f, nodes):
    return np.asarray(f(nodes), dtype=float)


def sphere_integral(f, n: int = 32, *, levels: int = 14, n_phi: int | None = None):
    """Integral of ``f`` over the unit sphere of directions [sr-weighted].

    ``f(mu)`` (vectorised over a 1-D array of ``mu = cos(theta)``; may return trailing axes, e.g.
    wavelengths) for an azimuthally symmetric integrand: ``2 pi int f(mu) dmu``. With ``n_phi``,
    ``f(mu, phi)`` is evaluated on the tensor grid (arrays of equal shape) with the periodic
    trapezoidal rule in ``phi`` (spectrally accurate for smooth integrands).
    """
    mu, w = graded_gauss_legendre(n, levels)
    if n_phi is None:
        return 2.0 * np.pi * np.tensordot(w, _apply(f, mu), axes=(0, 0))
    phi = 2.0 * np.pi * np.arange(n_phi) / n_phi
    m, p = np.meshgrid(mu, phi, indexing="ij")
    vals = np.asarray(f(m.ravel(), p.ravel()), dtype=float).reshape(m.shape + (-1,))
    return (2.0 * np.pi / n_phi) * np.tensordot(w, vals.sum(axis=1), axes=(0, 0)).squeeze()


def bin_integrals(f, edges, n: int = 32, *, levels: int = 14):
    """``2 pi int_{edges[i]}^{edges[i+1]} f(mu) dmu`` for each bin (sorted ``edges`` in [-1, 1]).

    Panels are the union of the bin edges and the graded breakpoints, so each bin is integrated
    to the accuracy of :func:`sphere_integral`.
    """
    edges = np.asarray(edges, dtype=float)
    allb = np.union1d(edges, graded_breakpoints(levels))
    allb = allb[(allb >= edges[0]) & (allb <= edges[-1])]
    mu, w = _composite(allb, n)
    vals = 2.0 * np.pi * w * _apply(f, mu)
    which = np.clip(np.searchsorted(edges, mu, side="right") - 1, 0, len(edges) - 2)
    return np.bincount(which, weights=vals, minlength=len(edges) - 1)


def legendre_moments(f, n_moments: int, n: int = 32):
    """``chi_l = 2 pi int f(mu) P_l(mu) dmu`` for l = 0..n_moments-1 (scalar-valued ``f``)."""
    mu, w = graded_gauss_legendre(n)
    fv = _apply(f, mu)
    eye = np.eye(n_moments)
    return np.array([2.0 * np.pi * np.sum(w * fv * np.polynomial.legendre.legval(mu, eye[l]))
                     for l in range(n_moments)])


def hg_cdf(g, mu):
    """CDF in mu of HG, ``(1 - g)(1 + mu) / (sqrt(a) (1 + g + sqrt(a)))``, ``a = 1 + g^2 - 2 g mu``.

    Algebraically equal to the textbook ``(1 - g^2) / (2g) [a^-1/2 - 1/(1 + g)]`` (rationalise
    the bracket: ``(1 + g)^2 - a = 2g (1 + mu)``), without the division by g.
    """
    g, mu = float(g), np.asarray(mu, dtype=float)
    sa = np.sqrt(1.0 + g * g - 2.0 * g * mu)
    return (1.0 - g) * (1.0 + mu) / (sa * (1.0 + g + sa))


def hg_inverse_cdf_textbook(g, u):
    """``mu = (1 + g^2 - ((1 - g^2) / (1 - g + 2 g u))^2) / (2g)`` (g != 0)."""
    u = np.asarray(u, dtype=float)
    return (1.0 + g * g - ((1.0 - g * g) / (1.0 - g + 2.0 * g * u)) ** 2) / (2.0 * g)


def hg_inverse_cdf_polynomial(g, u):
    """``mu = [s + g (s^2 + 3)/2 + g^2 s + g^3 (s^2 - 1)/2] / (1 + g s)^2``, ``s = 2u - 1``."""
    s = 2.0 * np.asarray(u, dtype=float) - 1.0
    return (s + g * (s * s + 3) / 2 + g * g * s + g**3 * (s * s - 1) / 2) / (1 + g * s) ** 2


def rayleigh_cdf(rho, mu):
    """CDF in mu of the Rayleigh phase function with depolarisation ``rho``."""
    gam = rho / (2.0 - rho)
    mu = np.asarray(mu, dtype=float)
    return 3.0 / (8.0 * (1.0 + 2.0 * gam)) * ((1.0 + 3.0 * gam) * (mu + 1.0)
                                              + (1.0 - gam) * (mu**3 + 1.0) / 3.0)


def bodhaine_eq30_tau(lam_um):
    """Bodhaine et al. (1999) eq. 30: their fit to their own Rayleigh optical depths for
    1013.25 hPa, 45 deg latitude, sea level, 360 ppm CO2 (lambda in micrometres)."""
    x = np.asarray(lam_um, dtype=float)
    return 0.0021520 * (1.0455996 - 341.29061 * x**-2 - 0.90230850 * x**2) / (
        1.0 + 0.0027059889 * x**-2 - 85.968563 * x**2
    )


def hansen_travis_tau(lam_um):
    """Hansen & Travis (1974), Space Sci. Rev. 16, 527: Rayleigh optical depth at
    1013.25 hPa, ``0.008569 lambda^-4 (1 + 0.0113 lambda^-2 + 0.00013 lambda^-4)``."""
    x = np.asarray(lam_um, dtype=float)
    return 0.008569 * x**-4 * (1.0 + 0.0113 * x**-2 + 0.00013 * x**-4)
