"""The eigen-solution's derivative by perturbation theory (``_solver._eig_pair``) against
autodiff through the Cholesky factorisation and ``eigh`` it replaces, and against central
differences, on random problems of the solver's structure (P symmetric positive definite, R
symmetric, P R with positive distinct eigenvalues) and on the solver's own matrices."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pmastro.planeparallel import _solver as S

pytestmark = pytest.mark.skipif(not jax.config.jax_enable_x64, reason="float64 checks")


def _plain(p, r):
    """The forward of ``_eig_pair`` differentiated by ordinary autodiff."""
    ev, lc, lc_inv, yv = S._cholesky_eigh(p, r)
    return ev, lc @ yv, jnp.swapaxes(lc_inv, 1, 2) @ yv


def _problem(seed, n=6, batch=3):
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(2):
        a = rng.normal(size=(batch, n, n))
        out.append(a @ np.swapaxes(a, 1, 2) + n * np.eye(n))  # SPD
    p, r = out
    dirs = [rng.normal(size=(batch, n, n)) for _ in range(2)]
    dp, dr = (0.5 * (d + np.swapaxes(d, 1, 2)) for d in dirs)
    return (jnp.asarray(p), jnp.asarray(r)), (jnp.asarray(dp), jnp.asarray(dr))


def _normalised(ev, vr, vl):
    """Eigenvectors up to the sign eigh picks: make the largest entry of each Vr column > 0."""
    sgn = jnp.sign(jnp.take_along_axis(vr, jnp.argmax(jnp.abs(vr), axis=1)[:, None, :], 1))
    return ev, vr * sgn, vl * sgn


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_eig_pair_jvp_matches_autodiff(seed):
    primals, tangents = _problem(seed)
    got = jax.jvp(S._eig_pair, primals, tangents)
    want = jax.jvp(_plain, primals, tangents)
    for g, w in zip(jax.tree.leaves(got), jax.tree.leaves(want), strict=True):
        np.testing.assert_allclose(np.asarray(g), np.asarray(w), rtol=1e-9,
                                   atol=1e-11 * float(np.max(np.abs(w))))


@pytest.mark.parametrize("seed", [3, 4])
def test_eig_pair_jvp_matches_central_differences(seed):
    (p, r), (dp, dr) = _problem(seed)
    f = lambda p, r: _normalised(*S._eig_pair(p, r))  # the sign fix has zero derivative
    _, tan = jax.jvp(f, (p, r), (dp, dr))
    h = 1e-6
    for t, a, b in zip(tan, f(p + h * dp, r + h * dr), f(p - h * dp, r - h * dr), strict=True):
        fd = (a - b) / (2 * h)
        np.testing.assert_allclose(np.asarray(t), np.asarray(fd), rtol=1e-5,
                                   atol=1e-7 * float(np.max(np.abs(fd))))


@pytest.mark.slow  # 85 s (two gradient compilations): keeps the default run under 15 min
def test_eig_pair_identities_and_solver_gradient():
    """Vl^T Vr = I and Vr^T R Vr = diag(ev) hold (what the derivative keeps to first order), and
    the solver's gradient is the same with the perturbation-theory derivative as with autodiff
    through Cholesky and eigh (two HG layers, nstr 8)."""
    (p, r), _ = _problem(5)
    ev, vr, vl = S._eig_pair(p, r)
    eye = np.broadcast_to(np.eye(p.shape[1]), p.shape)
    np.testing.assert_allclose(np.swapaxes(vl, 1, 2) @ vr, eye, atol=1e-12)
    np.testing.assert_allclose(np.swapaxes(vr, 1, 2) @ r @ vr, eye * np.asarray(ev)[:, None, :],
                               atol=1e-10 * float(np.max(ev)))

    from pmastro.phase import HenyeyGreenstein
    from pmastro.planeparallel import Layers, solve

    def loss(tau, ssa, g, alb):
        s = solve(Layers(tau, ssa, phase=HenyeyGreenstein(g)), mu0=0.6, view_mu=[0.3, 1.0],
                  view_dphi_deg=[0.0, 90.0], albedo=alb, nstr=8)
        return jnp.sum(s.toa_up_reflectance) + jnp.sum(s.boa_down_diffuse_I) + s.boa_diffuse_down

    args = (jnp.asarray([0.4, 3.0]), jnp.asarray([0.95, 0.999]), jnp.asarray(0.8),
            jnp.asarray(0.2))
    grads = {}
    old = S.EIG_JVP
    try:
        for flag in (True, False):
            S.EIG_JVP = flag
            jax.clear_caches()
            grads[flag] = jax.grad(loss, argnums=(0, 1, 2, 3))(*args)
    finally:
        S.EIG_JVP = old
        jax.clear_caches()
    for a, b in zip(grads[True], grads[False], strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-9)
