"""Transmittance estimators against closed forms and converged quadrature."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import X64  # noqa: E402
from jax.test_util import check_grads

from pmastro import media, phase
from pmastro.transmittance import (
    DeltaTracking,
    Exact,
    GaussLegendre,
    RatioTracking,
    RayMarching,
    ResidualRatioTracking,
    sample_free_flight,
)

N_MC = 20000  # >= 1e4 samples per unbiasedness check
K_SIGMA = 4.0  # mean within 4 standard errors: two-sided false-alarm rate 6e-5 per check


def unit(v):
    v = np.asarray(v, float)
    return jnp.asarray(v / np.linalg.norm(v))


def shell_grid():
    n = 24
    c = (np.arange(n) + 0.5) / n * 2 - 1
    z, y, x = np.meshgrid(c, c, c, indexing="ij")
    r = np.sqrt(x**2 + y**2 + z**2)
    d = np.exp(-0.5 * ((r - 0.6) / 0.12) ** 2) * (1 + 0.5 * np.cos(5 * x) * np.sin(3 * y))
    d[:, :, :3] = 0.0  # empty voxels
    return media.Grid(d / d.max(), [[-1, -1, -1], [1, 1, 1]], sigma_t=3.0, majorant_block=4)


CASES = {
    "homogeneous": (media.Homogeneous(0.7, bounds=[[-1, -1, -1], [1, 1, 1]]),
                    jnp.array([-3.0, 0.1, 0.2]), unit([1, 0.05, 0.0])),
    "grid": (shell_grid(), jnp.array([0.05, -0.1, 4.0]), unit([0.02, 0.1, -1.0])),
    "particles": (media.Particles([[0.1, 0.0, 0.0], [-0.2, 0.1, 0.1], [0.0, -0.2, 0.3]],
                                  [0.1, 0.2, 0.15], [0.2, 0.5, 0.3], sigma_t=0.25),
                  jnp.array([0.0, 0.0, -3.0]), unit([0.01, 0.0, 1.0])),
}


def reference_T(medium, o, d):
    if medium.has_exact_optical_depth:
        tau, _ = Exact().optical_depth(medium, o, d, 100.0)
    else:
        tau, _ = RayMarching(20000).optical_depth(medium, o, d, 100.0)
    return float(np.exp(-tau[0]))


@pytest.mark.parametrize("name", list(CASES))
@pytest.mark.parametrize("est", [DeltaTracking(), RatioTracking(), ResidualRatioTracking()],
                         ids=["delta", "ratio", "residual"])
def test_trackers_unbiased(name, est):
    medium, o, d = CASES[name]
    ref = reference_T(medium, o, d)
    assert 0.05 < ref < 0.95, ref  # a case where the estimators have something to do
    keys = jax.random.split(jax.random.key(7), N_MC)
    res = jax.jit(jax.vmap(lambda k: est(medium, o, d, 100.0, k)))(keys)
    T = np.asarray(res.T[:, 0])
    assert not np.any(np.asarray(res.truncated))
    se = max(T.std(ddof=1), 1e-12) / np.sqrt(N_MC)
    assert abs(T.mean() - ref) < K_SIGMA * se + (1e-9 if X64 else 1e-6), (T.mean(), ref, se)


def test_residual_tracking_is_exact_and_free_in_homogeneous_medium():
    medium, o, d = CASES["homogeneous"]
    res = ResidualRatioTracking()(medium, o, d, 100.0, jax.random.key(0))
    np.testing.assert_allclose(res.T, [reference_T(medium, o, d)], rtol=1e-12 if X64 else 1e-5)
    assert int(res.lookups) == 0


def test_tracking_lookups_skip_empty_space():
    g = shell_grid()
    o, d = jnp.array([0.05, -0.1, 4.0]), unit([0.02, 0.1, -1.0])
    keys = jax.random.split(jax.random.key(1), 2000)
    res = jax.vmap(lambda k: RatioTracking()(g, o, d, 100.0, k))(keys)
    tau_path = 3.0 * 2.0  # global majorant 3 over the 2-unit chord
    assert float(np.mean(res.lookups)) < tau_path  # the DDA majorant grid saves lookups


@pytest.mark.parametrize("tau", [1e-8, 1e-4, 1.0, 30.0, 1e3])
def test_exact_relative_error(tau):
    if not X64:
        pytest.skip("float64 accuracy check")
    L = 2.0
    h = media.Homogeneous(tau / L, bounds=[[0, -1, -1], [L, 1, 1]])
    o, d = jnp.array([-1.0, 0.0, 0.0]), jnp.array([1.0, 0.0, 0.0])
    t, _ = Exact().optical_depth(h, o, d, 10.0)
    assert abs(float(t[0]) - tau) / tau < 1e-6
    T = Exact()(h, o, d, 10.0).T[0]
    if tau < 700:
        assert abs(float(T) - np.exp(-tau)) / np.exp(-tau) < 1e-6
    # 1 - T where T ~ 1: from tau via expm1 (what integrators use for absorbed fractions)
    np.testing.assert_allclose(-np.expm1(-float(t[0])), -np.expm1(-tau), rtol=1e-6)
    # particles: a central ray through one kernel, column = w/(2 pi s^2) exactly
    s = 0.1
    w = tau * 2 * np.pi * s**2
    p = media.Particles([[0.0, 0.0, 0.0]], [s], [w], sigma_t=1.0, truncation=40.0)
    t, _ = Exact().optical_depth(p, jnp.array([-10.0, 0.0, 0.0]), d, 100.0)
    assert abs(float(t[0]) - tau) / tau < 1e-6


def test_ray_marching_converges_at_second_order():
    # the box cuts the shell where its density is not ~0, so the integrand has non-zero
    # derivatives at the segment ends: the midpoint rule's O(h^2) term is visible (for an
    # integrand that vanishes smoothly at both ends it converges much faster)
    medium = media.SphericalShell(0.5, 0.3, 2.0, sigma_t=1.0, bounds=[[-0.6] * 3, [0.6] * 3])
    o, d = jnp.array([0.1, 0.05, -3.0]), unit([0.0, 0.02, 1.0])
    ref, _ = GaussLegendre(512).optical_depth(medium, o, d, 100.0)
    ns = [8, 16, 32, 64]
    errs = [abs(float(RayMarching(n).optical_depth(medium, o, d, 100.0)[0][0] - ref[0]))
            for n in ns]
    slopes = np.diff(np.log2(errs))
    assert np.all(np.abs(slopes + 2.0) < 0.25), slopes


def test_gauss_legendre_converges_fast_on_smooth_field():
    medium = media.SphericalShell(0.5, 0.15, 2.0, sigma_t=1.0)
    o, d = jnp.array([0.1, 0.05, -3.0]), unit([0.0, 0.02, 1.0])
    ref, _ = GaussLegendre(512).optical_depth(medium, o, d, 100.0)
    e16 = abs(float(GaussLegendre(16).optical_depth(medium, o, d, 100.0)[0][0] - ref[0]))
    e64 = abs(float(GaussLegendre(64).optical_depth(medium, o, d, 100.0)[0][0] - ref[0]))
    assert e64 < 1e-3 * e16 or e64 < 1e-12


def _grid_T(est, density):
    g = media.Grid(density, [[-1, -1, -1], [1, 1, 1]], sigma_t=2.0)
    o, d = jnp.array([0.1, 0.2, 3.0]), unit([0.05, -0.1, -1.0])
    return est(g, o, d, 100.0).T[0]


@pytest.mark.parametrize("est", [GaussLegendre(24), RayMarching(32)], ids=["gl", "march"])
def test_deterministic_gradients_match_finite_differences(est):
    if not X64:
        pytest.skip("finite differences need float64")
    rng = np.random.default_rng(3)
    dens = jnp.asarray(rng.random((6, 6, 6)))
    check_grads(lambda x: _grid_T(est, x), (dens,), order=1, modes=("fwd", "rev"))
    zero = jnp.zeros((6, 6, 6))
    g = jax.grad(lambda x: _grid_T(est, x))(zero)
    assert np.all(np.isfinite(np.asarray(g))) and float(jnp.sum(jnp.abs(g))) > 0
    # particles (closed form) w.r.t. weights and widths, including zero weight
    o, d = jnp.array([-3.0, 0.0, 0.05]), unit([1.0, 0.02, 0.0])

    def T_p(w, s):
        p = media.Particles([[0.0, 0.0, 0.0], [0.2, 0.1, 0.0]], s, w, sigma_t=1.0)
        return Exact()(p, o, d, 100.0).T[0]

    check_grads(T_p, (jnp.array([0.3, 0.1]), jnp.array([0.1, 0.2])), order=1,
                modes=("fwd", "rev"))
    gw = jax.grad(T_p)(jnp.zeros(2), jnp.array([0.1, 0.2]))
    assert np.all(np.isfinite(np.asarray(gw)))


def test_ratio_tracking_gradient_is_unbiased_with_common_random_numbers():
    if not X64:
        pytest.skip("finite differences need float64")
    keys = jax.random.split(jax.random.key(0), 4096)
    est = RatioTracking(max_events=64, loop="scan", majorant=1.0)  # sigma-independent steps

    def mean_T(sigma):
        h = media.Homogeneous(sigma[None], bounds=[[0, -1, -1], [2, 1, 1]])
        o, d = jnp.array([-1.0, 0.0, 0.0]), jnp.array([1.0, 0.0, 0.0])
        r = jax.vmap(lambda k: est(h, o, d, 10.0, k))(keys)
        return r.T[:, 0].mean()

    # against the finite difference of the same estimator (common random numbers) ...
    check_grads(mean_T, (jnp.array(0.4),), order=1, modes=("fwd", "rev"))
    # ... and the exact derivative d exp(-2 s)/ds within Monte Carlo error
    g = float(jax.grad(mean_T)(jnp.array(0.4)))
    assert abs(g - (-2 * np.exp(-0.8))) < 0.05


def test_free_flight_distribution_matches_beer_lambert():
    h = media.Homogeneous(1.3, bounds=[[0, -1, -1], [3, 1, 1]])
    o, d = jnp.array([0.0, 0.0, 0.0]), jnp.array([1.0, 0.0, 0.0])
    keys = jax.random.split(jax.random.key(5), N_MC)
    ff = jax.vmap(lambda k: sample_free_flight(h, o, d, 100.0, k))(keys)
    t = np.asarray(ff.t)
    coll = np.asarray(ff.collided)
    # P(collide before s) = 1 - exp(-1.3 s), escapes with prob exp(-3.9)
    p_esc = np.exp(-3.9)
    assert abs((~coll).mean() - p_esc) < K_SIGMA * np.sqrt(p_esc * (1 - p_esc) / N_MC)
    for s in [0.2, 0.7, 1.5]:
        p = 1 - np.exp(-1.3 * s)
        assert abs((t < s).mean() - p) < K_SIGMA * np.sqrt(p * (1 - p) / N_MC)
    # heterogeneous: a grid; P(escape) = T of the whole chord
    g, o2, d2 = CASES["grid"]
    ff = jax.vmap(lambda k: sample_free_flight(g, o2, d2, 100.0, k))(keys)
    Tref = reference_T(g, o2, d2)
    esc = 1.0 - np.asarray(ff.collided).mean()
    assert abs(esc - Tref) < K_SIGMA * np.sqrt(Tref * (1 - Tref) / N_MC)


def test_hard_cases_thick_and_thin():
    thick = media.Homogeneous(500.0, bounds=[[0, -1, -1], [2, 1, 1]])  # tau = 1e3
    thin = media.Homogeneous(5e-9, bounds=[[0, -1, -1], [2, 1, 1]])  # tau = 1e-8
    o, d = jnp.array([-1.0, 0.0, 0.0]), jnp.array([1.0, 0.0, 0.0])
    key = jax.random.key(0)
    for est in [DeltaTracking(), RatioTracking(), ResidualRatioTracking(), RayMarching(16),
                GaussLegendre(8), Exact()]:
        r_thick = est(thick, o, d, 10.0, key)
        r_thin = est(thin, o, d, 10.0, key)
        assert np.all(np.isfinite(np.asarray(r_thick.T))) and float(r_thick.T[0]) < 1e-100
        assert np.all(np.isfinite(np.asarray(r_thin.T)))
        assert abs(float(r_thin.T[0]) - 1.0) < 1e-6
    # thin medium: gradient of T w.r.t. sigma finite, = -L
    g = jax.grad(lambda s: Exact()(media.Homogeneous(s, bounds=[[0, -1, -1], [2, 1, 1]]),
                                   o, d, 10.0).T[0])(jnp.asarray(5e-9))
    np.testing.assert_allclose(g, -2.0, rtol=1e-6)


def test_spectral_tracking_per_wavelength():
    h = media.Homogeneous(jnp.array([0.2, 0.6, 1.2]), bounds=[[0, -1, -1], [1, 1, 1]])
    o, d = jnp.array([-1.0, 0.0, 0.0]), jnp.array([1.0, 0.0, 0.0])
    keys = jax.random.split(jax.random.key(2), N_MC)
    for est in [DeltaTracking(), RatioTracking()]:
        T = np.asarray(jax.vmap(lambda k, est=est: est(h, o, d, 10.0, k))(keys).T)
        ref = np.exp(-np.array([0.2, 0.6, 1.2]))
        se = T.std(axis=0, ddof=1) / np.sqrt(N_MC) + 1e-12
        assert np.all(np.abs(T.mean(axis=0) - ref) < K_SIGMA * se)


def test_estimators_survive_jit_vmap():
    medium, o, d = CASES["grid"]
    for est in [GaussLegendre(8), RayMarching(8), RatioTracking(), DeltaTracking()]:
        f = eqx.filter_jit(lambda m, k, est=est: est(m, o, d, 100.0, k).T)
        assert f(medium, jax.random.key(0)).shape == (1,)


def test_estimator_errors():
    with pytest.raises(ValueError, match="RayMarching.num_steps"):
        RayMarching(0)
    with pytest.raises(ValueError, match="GaussLegendre.num_nodes"):
        GaussLegendre(-3)
    with pytest.raises(ValueError, match="RatioTracking.max_events"):
        RatioTracking(max_events=0)
    with pytest.raises(ValueError, match="loop"):
        DeltaTracking(loop="for")
    g, o, d = CASES["grid"]
    with pytest.raises(TypeError, match="closed-form"):
        Exact()(g, o, d, 10.0)
    with pytest.raises(TypeError, match="key"):
        RatioTracking()(g, o, d, 10.0)
    with pytest.raises(ValueError, match="channel"):
        sample_free_flight(g, o, d, 10.0, jax.random.key(0), channel=3)


def test_truncation_is_reported():
    thick = media.Homogeneous(50.0, bounds=[[0, -1, -1], [2, 1, 1]])
    o, d = jnp.array([-1.0, 0.0, 0.0]), jnp.array([1.0, 0.0, 0.0])
    r = RatioTracking(max_events=5)(thick, o, d, 10.0, jax.random.key(0))
    assert bool(r.truncated)
    r = RatioTracking(max_events=4096)(thick, o, d, 10.0, jax.random.key(0))
    assert not bool(r.truncated)


@pytest.mark.parametrize("g", [0.0, 0.6])
def test_scattering_phase_is_carried(g):
    m = media.Homogeneous(1.0, 0.5, phase.HenyeyGreenstein(g))
    assert m.scatters and not m.emits
    np.testing.assert_allclose(m.sigma_s(jnp.zeros(3)), [0.5])
