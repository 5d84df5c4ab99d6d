"""Atmosphere estimation from a small synthetic image."""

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


def test_synthetic_estimation_covers_truth(bands4, lut4):
    rng = np.random.default_rng(11)
    rho = _scene(bands4, rng)
    aod, alpha = 0.45, 1.1
    toa = np.asarray(forward(jnp.asarray(rho), lut4.terms(aod, alpha, *GEO)))
    toa = toa + 0.002 * rng.normal(size=toa.shape)
    post = estimate_atmosphere(toa, lut4, bands4, GEO, noise_sd=0.002, n_steps=300, n_burn=100)
    lo, hi = post.aod_interval_95
    assert lo <= aod <= hi
    assert 0.0 < post.aod_550_sd < 0.2
    assert post.angstrom_interval_95[0] <= alpha <= post.angstrom_interval_95[1]
    assert 0.2 < post.acceptance < 0.9
    assert post.terms_cov.shape == (4, 3, 3)
    assert np.all(np.linalg.eigvalsh(post.terms_cov) > -1e-12)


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
