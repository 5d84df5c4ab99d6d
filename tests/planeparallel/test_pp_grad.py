"""Gradients w.r.t. tau, ssa, g, surface albedo and mu0 against finite differences (float64)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

from pmastro.phase import HenyeyGreenstein, Rayleigh, mix
from pmastro.planeparallel import Layers, solve

pytestmark = pytest.mark.skipif(not jax.config.jax_enable_x64,
                                reason="finite differences need float64")

VIEW = dict(view_mu=jnp.array([0.3, 0.7, 1.0]), view_dphi_deg=jnp.array([0.0, 120.0]))


def _outputs(params, nstr=8):
    tau, ssa, g, albedo, mu0 = params
    ray = Rayleigh()
    hg = HenyeyGreenstein(g)
    phases = (ray, mix((ray, hg), jnp.array([0.4, 0.6])))
    lay = Layers(tau, ssa, phase=phases)
    s = solve(lay, mu0=mu0, albedo=albedo, nstr=nstr, **VIEW)
    return jnp.concatenate([s.toa_up_reflectance.ravel(), s.boa_down_diffuse_I.ravel(),
                            jnp.stack([s.toa_up, s.boa_diffuse_down, s.boa_up, s.S_bottom,
                                       s.T_mu0_total]), s.T_up])


PARAMS = (jnp.array([0.3, 0.8]), jnp.array([1.0, 0.93]), jnp.array(0.72), jnp.array(0.2),
          jnp.array(0.55))


def test_gradients_match_finite_differences():
    weights = jnp.asarray(np.random.default_rng(0).uniform(0.5, 1.5, 20))
    f = jax.jit(lambda *p: jnp.dot(weights, _outputs(p)))
    interior = (PARAMS[0], jnp.array([0.98, 0.93]), *PARAMS[2:])  # FD steps stay in [0, 1]
    check_grads(f, interior, order=1, modes=("rev",), eps=1e-5, atol=1e-6, rtol=1e-5)


@pytest.mark.slow  # 20-95 s: keeps the default run under 15 min on 2 cores (README)
def test_jacobian_each_input_by_central_differences():
    """Every output w.r.t. each scalar input (forward mode) vs explicit central differences."""
    f = jax.jit(lambda p: _outputs(p))
    jac = jax.jit(jax.jacfwd(_outputs))(PARAMS)
    h = 1e-5
    for k, name in enumerate(["tau", "ssa", "g", "albedo", "mu0"]):
        x = PARAMS[k]
        idx = [(0,), (1,)] if x.ndim else [()]
        for ix in idx:
            if name == "ssa" and ix == (0,):
                continue  # ssa = 1 exactly: only the one-sided difference exists
            plus = list(PARAMS)
            minus = list(PARAMS)
            plus[k] = x.at[ix].add(h)
            minus[k] = x.at[ix].add(-h)
            fd = (f(tuple(plus)) - f(tuple(minus))) / (2 * h)
            ad = jac[k][(..., *ix)]
            np.testing.assert_allclose(ad, fd, rtol=2e-5, atol=2e-7, err_msg=f"{name}{ix}")


def test_gradient_at_ssa_one_is_one_sided_difference():
    f = jax.jit(lambda s: _outputs((PARAMS[0], jnp.stack([s, PARAMS[1][1]]), *PARAMS[2:]))[-7])
    g_ad = jax.grad(f)(jnp.array(1.0))
    h = 1e-4  # second-order one-sided difference
    g_fd = (3 * f(jnp.array(1.0)) - 4 * f(jnp.array(1.0 - h)) + f(jnp.array(1.0 - 2 * h))) / (2 * h)
    assert np.isfinite(g_ad)
    np.testing.assert_allclose(g_ad, g_fd, rtol=1e-4)


@pytest.mark.slow  # 20-95 s: keeps the default run under 15 min on 2 cores (README)
def test_vmap_over_wavelength_like_batch():
    def one(tau):
        return _outputs((tau, PARAMS[1], PARAMS[2], PARAMS[3], PARAMS[4]))

    taus = jnp.stack([PARAMS[0] * s for s in (0.5, 1.0, 2.0)])
    batched = jax.jit(jax.vmap(one))(taus)
    for i in range(3):
        np.testing.assert_allclose(batched[i], one(taus[i]), rtol=1e-10)
