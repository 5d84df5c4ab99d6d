"""Forward model, lookup table and per-pixel inversion."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _dehaze_common import GEO, bands4_fixture, lut4_fixture  # noqa: F401
from jax.test_util import check_grads

from pmastro.dehaze import (
    build_lut,
    check_geometry,
    direct_terms,
    forward,
    invert,
    invert_with_uncertainty,
)

pytestmark = pytest.mark.skipif(not jax.config.jax_enable_x64, reason="float64 tables")


def test_round_trip_recovers_surface_to_1e_6(lut4):
    rng = np.random.default_rng(0)
    rho = rng.uniform(0.0, 0.8, size=(4, 16, 16))
    for aod, alpha in ((0.05, 0.3), (0.4, 1.3), (1.0, 2.2)):
        t = lut4.terms(aod, alpha, *GEO)
        back = invert(forward(jnp.asarray(rho), t), t)
        np.testing.assert_allclose(back, rho, atol=1e-6)
        np.testing.assert_allclose(back, rho, atol=1e-12)  # exact algebra in float64


def test_exact_geometry_table_matches_direct_solves(lut4, bands4):
    for aod, alpha in ((0.03, 1.0), (0.234, 1.1), (0.77, 1.9), (1.3, 0.2)):
        d = direct_terms(bands4, aod_550=aod, angstrom_exponent=alpha, sun_zenith_deg=GEO[0],
                         view_zenith_deg=GEO[1], relative_azimuth_deg=GEO[2])
        t = lut4.terms(aod, alpha, *GEO)
        # only the AOD axis is interpolated (cubic in sqrt(tau_a), 31 nodes); measured max over
        # 44 random points: path 2.0e-5, T_down 1.1e-4, T_up 6.9e-5, S 1.4e-4
        for k in ("path", "t_down", "t_up", "s"):
            np.testing.assert_allclose(getattr(t, k), getattr(d, k), atol=2e-4, err_msg=k)
        np.testing.assert_allclose(t.path, d.path, atol=3e-5)  # measured max 2e-5 (44 points)


def test_table_over_sun_zenith_matches_direct_solves(bands4):
    b = bands4[:1]
    lut = build_lut(b, n_tau=12, tau_max=1.5, sun_zenith_deg=[24, 32, 40, 48, 56],
                    view_zenith_deg=GEO[1], relative_azimuth_deg=GEO[2])
    rng = np.random.default_rng(3)
    worst = 0.0
    for _ in range(6):
        aod, alpha, sz = rng.uniform(0.05, 1.0), rng.uniform(0.5, 2.0), rng.uniform(26, 54)
        d = direct_terms(b, aod_550=aod, angstrom_exponent=alpha, sun_zenith_deg=sz,
                         view_zenith_deg=GEO[1], relative_azimuth_deg=GEO[2])
        t = lut.terms(aod, alpha, sz, GEO[1], GEO[2])
        toa = lambda x: x.path + x.t * 0.2 / (1 - x.s * 0.2)
        worst = max(worst, float(np.max(np.abs(np.asarray(toa(t)) - np.asarray(toa(d))))))
    # bench (default 8-degree grid, 24 random points in 0-75 deg): max 3.5e-4 in TOA at 0.2
    assert worst < 3.5e-4


def test_band_integrated_table_matches_direct_band_integration(bands4):
    from pmastro.dehaze import band_integrated_terms

    b = bands4[:2]
    lut = build_lut(b, n_tau=12, tau_max=1.0, sun_zenith_deg=GEO[0], view_zenith_deg=GEO[1],
                    relative_azimuth_deg=GEO[2], n_wavelengths=3)
    for alpha, tol in ((1.3, 2e-5), (0.3, 1e-3)):  # exact rule at alpha_ref; else 2nd order
        d = band_integrated_terms(b, n_wavelengths=3, aod_550=0.3, angstrom_exponent=alpha,
                                  sun_zenith_deg=GEO[0], view_zenith_deg=GEO[1],
                                  relative_azimuth_deg=GEO[2])
        t = lut.terms(0.3, alpha, *GEO)
        for k in ("path", "t_down", "t_up", "s"):
            np.testing.assert_allclose(getattr(t, k), getattr(d, k), atol=tol, err_msg=k)


def test_table_is_differentiable(lut4):
    def f(x):
        t = lut4.terms(x[0], x[1], GEO[0], GEO[1], GEO[2])
        return jnp.sum(t.path) + jnp.sum(t.t) + jnp.sum(t.s)

    x = jnp.array([0.31, 1.2])
    assert np.all(np.isfinite(jax.grad(f)(x)))
    g = jax.grad(lambda x: jnp.sum(lut4.terms(x[0], x[1], *GEO).path))(x)
    assert g[0] > 0  # more aerosol, more path reflectance
    check_grads(f, (x,), order=1, modes=("fwd", "rev"), atol=1e-5, rtol=1e-4)


def test_inversion_uncertainty_matches_monte_carlo(lut4):
    t = lut4.terms(0.3, 1.3, *GEO)
    rng = np.random.default_rng(1)
    nb = 4
    a = rng.normal(size=(nb, 3, 3)) * np.array([2e-3, 4e-3, 3e-3])[None, :, None]
    cov = np.einsum("bij,bkj->bik", a, a)  # (path, T, S) covariance, positive definite
    noise = 0.002
    rho_true = np.array([0.02, 0.1, 0.4])
    toa = np.asarray(forward(jnp.asarray(np.tile(rho_true, (nb, 1))), t))
    rho, sd = invert_with_uncertainty(jnp.asarray(toa), t, noise_sd=noise, terms_cov=cov)
    n = 40000
    p0, tt0, s0 = (np.asarray(x) for x in (t.path, t.t, t.s))
    for b in range(nb):
        d = rng.multivariate_normal(np.zeros(3), cov[b], size=n)
        y = toa[b][None, :] + noise * rng.normal(size=(n, 3)) - (p0[b] + d[:, :1])
        mc = y / ((tt0[b] + d[:, 1:2]) + (s0[b] + d[:, 2:3]) * y)
        # first-order propagation vs Monte Carlo: within 5 % (MC standard error ~0.4 %)
        np.testing.assert_allclose(np.asarray(sd[b]), mc.std(axis=0), rtol=0.05)
        np.testing.assert_allclose(np.asarray(rho[b]), rho_true, atol=1e-9)


def test_nodata_stays_nan(lut4):
    t = lut4.terms(0.3, 1.3, *GEO)
    toa = np.full((4, 3, 3), 0.1)
    toa[:, 1, 1] = np.nan
    rho, sd = invert_with_uncertainty(jnp.asarray(toa), t, noise_sd=0.002)
    assert np.isnan(rho[:, 1, 1]).all() and np.isnan(sd[:, 1, 1]).all()
    assert np.isfinite(np.delete(np.asarray(rho).reshape(4, -1), 4, axis=1)).all()


@pytest.mark.parametrize("geo,msg", [((90.0, 0, 0), "sun_zenith=90.0"),
                                     ((95.0, 0, 0), "sun_zenith=95.0"),
                                     ((30.0, 80.0, 0), "view_zenith=80.0"),
                                     ((float("nan"), 0, 0), "sun_zenith=nan")])
def test_geometry_out_of_range_is_named(geo, msg):
    with pytest.raises(ValueError, match=msg + r".*allowed range"):
        check_geometry(*geo)
