"""Levenberg-Marquardt recovers a synthetic shell within its covariance; matrix-free fits."""

import jax.numpy as jnp
import numpy as np
import optimistix as optx
from nebula_util import TRUTH, shell_problem

from pmastro import nebula


def test_lm_recovers_shell_within_covariance():
    model, space, data, sigma = shell_problem(n=24, nz=24, sigma=0.03, psf=0.8)
    res = nebula.fit_lm(model, space, data, nebula.Noise(sigma=sigma))
    assert res.successful and res.result == "successful"
    truth = space.pack(TRUTH)
    pull = (res.theta - truth) / res.stderr
    # 6 pulls, each N(0, 1) if the covariance is right: |pull| < 4 everywhere (p ~ 4e-4)
    assert np.all(np.abs(pull) < 4), pull
    # the joint chi^2 of the error with the covariance: 6 dof, 99.9 % quantile 22.5
    d = res.theta - truth
    assert d @ np.linalg.solve(res.covariance, d) < 22.5
    # residual chi^2 per dof ~ 1 (576 pixels: sd of chi2/dof is sqrt(2/570) = 0.06)
    assert abs(res.chi2 / res.dof - 1) < 0.25
    np.testing.assert_allclose(res.residuals, data - res.image)
    assert res.image.shape == data.shape


def test_mask_and_weights_drop_pixels():
    model, space, data, sigma = shell_problem(n=16, nz=16, sigma=0.03)
    bad = data.copy()
    bad[3:6, 3:6] = 50.0  # a "saturated star"
    mask = np.ones(data.shape, bool)
    mask[3:6, 3:6] = False
    res = nebula.fit_lm(model, space, bad, nebula.Noise(sigma=sigma), mask=mask)
    assert res.successful and res.dof == mask.sum() - 6
    assert np.all(np.abs((res.theta - space.pack(TRUTH)) / res.stderr) < 4)
    assert np.all(res.normalised_residuals[~mask] == 0)


def test_poisson_noise_fit():
    view = nebula.View(16, 16, 16, 2.4, 1.2)
    model = nebula.EmissionImage(nebula.SphericalShellDensity(), view, power=2)
    P = nebula.Parameter
    space = nebula.ParamSpace(model.shapes, {
        "x0": P(0.0, -0.5, 0.5), "y0": P(0.0, -0.5, 0.5), "radius": P(0.5, 0.1, 1.0),
        "width": P(0.15, 0.02, 0.4), "log_peak": P(3.0, -5.0, 8.0), "sky": P(1.0, 0.0, 50.0)})
    truth = {**TRUTH, "log_peak": np.log(20.0), "sky": 5.0}
    mu = np.asarray(model({k: jnp.asarray(v) for k, v in truth.items()}))
    counts = np.random.default_rng(4).poisson(mu).astype(float)
    res = nebula.fit_lm(model, space, counts, nebula.Noise("poisson"))
    assert res.successful
    pull = (res.theta - space.pack(truth)) / res.stderr
    assert np.all(np.abs(pull) < 4), pull


def test_matrix_free_axisymmetric_single_view():
    # a smooth axisymmetric truth, one view, emission ~ n (Abel inversion), log-density grid
    nr, ny = 12, 12
    dens = nebula.AxisymmetricDensity(nr, ny, 1.0, 0.5)
    r = (np.arange(nr) + 0.5) / nr
    y = (np.arange(ny) + 0.5) / ny - 0.5  # image height = 1 (square pixels)
    true = np.exp(-((r[None, :] - 0.5) ** 2) / 0.05 - y[:, None] ** 2 / 0.1) + 0.05
    view = nebula.View(ny, 2 * nr, 24, 2.0, 1.0)
    model = nebula.EmissionImage(dens, view, power=1)
    clean = np.asarray(model({"log_n": jnp.log(jnp.asarray(true)), "sky": jnp.asarray(0.0)}))
    sigma = 1e-3 * clean.max()
    data = clean + sigma * np.random.default_rng(0).standard_normal(clean.shape)
    P = nebula.Parameter
    space = nebula.ParamSpace(model.shapes, {"log_n": P(np.log(0.2), -20, 5),
                                             "sky": P(0.0, free=False)})
    reg = nebula.regulariser("smoothness", 1e-3, "log_n")
    res = nebula.fit_matrix_free(model, space, data, nebula.Noise(sigma=sigma), reg=reg,
                                 max_steps=3000)
    assert res.covariance is None
    assert res.result in ("successful", str(optx.RESULTS[optx.RESULTS.nonlinear_max_steps_reached]))
    est = np.exp(res.params["log_n"])
    err = np.linalg.norm(est - true) / np.linalg.norm(true)
    assert err < 0.1, err


def _deviance_residual_exact(d: float, m: float) -> float:
    """sign(m - d) sqrt(2 (m - d + d log(d/m))) in 50-digit decimal arithmetic."""
    from decimal import Decimal, localcontext

    with localcontext() as ctx:
        ctx.prec = 50
        dd, mm = Decimal(d), Decimal(m)
        dev = 2 * (mm - dd + (dd * (dd / mm).ln() if dd > 0 else 0))
        return (1.0 if mm > dd else -1.0) * float(max(dev, Decimal(0)).sqrt())


def test_poisson_deviance_residual_is_accurate_and_smooth():
    """Against 50-digit arithmetic from d = m (where the direct formula cancels: in float32 it
    rounded to 0 within ~3e-4 of the model, and the square root's derivative was inf) to
    far tails, in the precision in use: within 8 eps, with finite gradients."""
    import jax

    from pmastro.nebula._fit import _poisson_dev_residual

    dt = jnp.result_type(float)
    eps = float(jnp.finfo(dt).eps)
    grad = jax.jit(jax.grad(lambda d, m: _poisson_dev_residual(d, m), argnums=1))
    for d in (0.0, 1.0, 7.0, 100.0, 1e4):
        for e in (-0.5, -0.09, -1e-3, -1e-6, 0.0, 1e-7, 1e-4, 0.0999, 0.1, 0.5, 3.0, 100.0):
            m = d * (1 + e) if d else abs(e) + 1e-3
            dj, mj = jnp.asarray(d, dt), jnp.asarray(m, dt)
            got = float(_poisson_dev_residual(dj, mj))
            want = _deviance_residual_exact(float(dj), float(mj))
            # (m rounded to the dtype is the input, so the bound is on the function alone)
            assert abs(got - want) <= 8 * eps * abs(want) + 1e-300, (d, m, got, want)
            assert np.isfinite(float(grad(dj, mj))), (d, m)
