"""Atmosphere estimation from a small synthetic image."""

import math
from statistics import NormalDist

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _dehaze_common import GEO, bands4_fixture, lut4_fixture  # noqa: F401

from pmastro.dehaze import Prior, dark_statistics, estimate_atmosphere, forward, log_posterior

pytestmark = pytest.mark.skipif(not jax.config.jax_enable_x64, reason="float64 tables")


def _scene(bands, rng, n=64):
    rho = rng.uniform(0.05, 0.35, size=(4, 1, 1)) * (1 + 0.1 * rng.normal(size=(4, n, n)))
    dark = np.array([b.dark_rho_mean for b in bands]) + rng.normal(size=4) * np.array(
        [b.dark_rho_sd for b in bands])
    rho = np.maximum(rho, dark[:, None, None] + 0.01)
    rho[:, : n // 8] = np.maximum(dark, 0.002)[:, None, None]
    return rho


def _hazed(bands, lut, rng, aod=0.45, alpha=1.1):
    rho = _scene(bands, rng)
    toa = np.asarray(forward(jnp.asarray(rho), lut.terms(aod, alpha, *GEO)))
    return toa + 0.002 * rng.normal(size=toa.shape)


def test_synthetic_estimation_covers_truth(bands4, lut4):
    aod, alpha = 0.45, 1.1
    toa = _hazed(bands4, lut4, np.random.default_rng(11), aod, alpha)
    post = estimate_atmosphere(toa, lut4, bands4, GEO, noise_sd=0.002)
    assert post.method == "grid" and np.isnan(post.acceptance)
    lo, hi = post.aod_interval_95
    assert lo <= aod <= hi
    assert 0.0 < post.aod_550_sd < 0.2
    assert post.angstrom_interval_95[0] <= alpha <= post.angstrom_interval_95[1]
    assert post.terms_cov.shape == (4, 3, 3)
    assert np.all(np.linalg.eigvalsh(post.terms_cov) > -1e-12)
    # the draws follow the grid posterior (4000 of them: mean within 4 standard errors)
    s = post.samples
    assert s.shape == (4000, 2)
    assert abs(s[:, 0].mean() - post.aod_550) < 4 * post.aod_550_sd / np.sqrt(4000)


def test_grid_posterior_equals_long_emcee_chain(bands4, lut4):
    """Two independent integrations of one posterior: the deterministic grid and a long emcee
    chain (16 walkers x 4000 steps, tau ~ 30 steps: ~1700 independent draws). The chain's
    mean has a standard error ~ sd / 40; 6 standard errors are allowed (and the sd to 10 %),
    so the test fails if the grid's box, resolution or weights were wrong. The interval ends
    are the chain's quantiles q, whose standard error is sqrt(q (1 - q) / n) / pdf(x_q) =
    0.065 sd at q = 0.025 and 0.037 sd at q = 0.16 for a near-Gaussian posterior and n = 1700;
    4 of them are allowed. (The bound was 0.1 sd: 1.5 standard errors at the 95 % ends, passed
    or failed by the chain's random stream; it failed on 2026-12-21 in a fresh venv, at
    0.116 sd, with the code it had passed with.)"""
    toa = _hazed(bands4, lut4, np.random.default_rng(12), 0.3, 1.5)
    g = estimate_atmosphere(toa, lut4, bands4, GEO, noise_sd=0.002)
    e = estimate_atmosphere(toa, lut4, bands4, GEO, noise_sd=0.002, method="emcee",
                            n_steps=4000, n_burn=500)
    assert 0.2 < e.acceptance < 0.9
    for m, sd, me, sde in ((g.aod_550, g.aod_550_sd, e.aod_550, e.aod_550_sd),
                           (g.angstrom_exponent, g.angstrom_exponent_sd, e.angstrom_exponent,
                            e.angstrom_exponent_sd)):
        assert abs(m - me) < 6 * sd / 40
        assert abs(sd / sde - 1) < 0.1

    def quantile_se(q, n=1700):  # in units of the posterior sd
        z = NormalDist().inv_cdf(q)
        return math.sqrt(q * (1 - q) / n) / NormalDist().pdf(z)

    for a, b, sd, q in ((g.aod_interval_95, e.aod_interval_95, g.aod_550_sd, 0.025),
                        (g.angstrom_interval_68, e.angstrom_interval_68, g.angstrom_exponent_sd,
                         0.16)):
        assert np.all(np.abs(np.subtract(a, b)) < 4 * quantile_se(q) * sd)


def test_grid_posterior_of_a_known_gaussian():
    """grid_posterior on a correlated Gaussian with a known answer (and a truncation)."""
    from pmastro.dehaze import grid_posterior
    from pmastro.dehaze._estimate import _marginal_quantiles, _trapezoid

    mu, sd, rho = np.array([0.3, 1.2]), np.array([0.02, 0.4]), 0.7
    cov = np.array([[sd[0] ** 2, rho * sd[0] * sd[1]], [rho * sd[0] * sd[1], sd[1] ** 2]])
    icov = np.linalg.inv(cov)

    def logp(x):
        d = np.asarray(x) - mu
        return jnp.asarray(-0.5 * np.einsum("ni,ij,nj->n", d, icov, d))

    xs, ys, w = grid_posterior(logp, (0.0, -0.5), (1.5, 3.0))
    mx, my = w.sum(1), w.sum(0)
    assert abs(mx @ xs - mu[0]) < 1e-3 * sd[0] and abs(my @ ys - mu[1]) < 1e-3 * sd[1]
    assert abs(np.sqrt(mx @ xs**2 - (mx @ xs) ** 2) / sd[0] - 1) < 2e-3
    q = _marginal_quantiles(xs, mx / _trapezoid(xs.size), (0.16, 0.84, 0.025, 0.975))
    z = np.array([-0.9944579, 0.9944579, -1.959964, 1.959964])
    assert np.allclose(q, mu[0] + z * sd[0], atol=5e-3 * sd[0])
    # half of the mass cut off by the box: the grid finds the truncated mean
    xs, ys, w = grid_posterior(logp, (0.3, -0.5), (1.5, 3.0))
    assert abs(w.sum(1) @ xs - (0.3 + sd[0] * np.sqrt(2 / np.pi))) < 2e-3 * sd[0]
    q = _marginal_quantiles(xs, w.sum(1) / _trapezoid(xs.size), (0.5,))
    assert abs(q[0] - (0.3 + 0.6744898 * sd[0])) < 5e-3 * sd[0]


def test_bad_method_is_named(bands4, lut4):
    toa = _hazed(bands4, lut4, np.random.default_rng(1))
    with pytest.raises(ValueError, match="method='mcmc' is not allowed"):
        estimate_atmosphere(toa, lut4, bands4, GEO, method="mcmc")


def test_log_posterior_is_minus_inf_outside_prior_never_nan(bands4, lut4):
    d = dark_statistics(np.full((4, 20, 20), 0.08) + np.arange(4)[:, None, None] * 0.01)
    args = (jnp.asarray(d.value), jnp.asarray(d.sigma_obs + 1e-3),
            jnp.asarray([b.dark_rho_mean for b in bands4]),
            jnp.asarray([b.dark_rho_sd for b in bands4]))
    f = jax.jit(jax.vmap(lambda th: log_posterior(th, lut4, GEO, *args, Prior())))
    th = jnp.array([[-0.1, 1.0], [0.2, 1.0], [2.0, 1.0], [0.2, 5.0], [0.0, 1.0]])
    v = np.asarray(f(th))
    assert not np.any(np.isnan(v))
    assert np.isfinite(v[1]) and np.all(np.isneginf(v[[0, 2, 3, 4]]))
    g = jax.grad(lambda th: log_posterior(th, lut4, GEO, *args, Prior()))(jnp.array([0.2, 1.0]))
    assert np.all(np.isfinite(g))


def test_too_few_valid_pixels_is_named():
    a = np.full((3, 8, 8), np.nan)
    with pytest.raises(ValueError, match="only 0 valid pixels"):
        dark_statistics(a)
