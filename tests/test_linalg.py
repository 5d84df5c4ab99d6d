"""pmastro._linalg: LU solve and SPD square root in plain JAX, and the guard that keeps the
plane-parallel solver free of the LAPACK calls that deadlock jaxlib 0.10 (see the module)."""

import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

from pmastro._linalg import solve, sqrt_spd
from pmastro.planeparallel import Atmosphere
from pmastro.planeparallel import solve as pp_solve

X64 = jax.config.jax_enable_x64
RTOL = 1e-10 if X64 else 2e-4


def _rand(n, k, seed):
    rng = np.random.default_rng(seed)
    return rng.normal(size=(n, n)), rng.normal(size=(n, k))


@pytest.mark.parametrize("n", [1, 2, 7, 32])
def test_solve_matches_numpy(n):
    a, b = _rand(n, 3, n)
    x = solve(jnp.asarray(a), jnp.asarray(b))
    np.testing.assert_allclose(np.asarray(x), np.linalg.solve(a, b), rtol=RTOL * 100,
                               atol=RTOL * 100)


def test_solve_needs_pivoting():
    """A zero leading pivot (and a tiny one) fail without row exchanges."""
    a = np.array([[0.0, 2.0, 1.0], [1.0, 1e-12, 3.0], [4.0, 1.0, 0.0]])
    b = np.eye(3)
    x = np.asarray(solve(jnp.asarray(a), jnp.asarray(b)))
    np.testing.assert_allclose(a @ x, b, atol=RTOL * 10)


def test_solve_vmaps_like_a_loop():
    rng = np.random.default_rng(3)
    a = rng.normal(size=(5, 6, 6))
    b = rng.normal(size=(5, 6, 2))
    got = jax.vmap(solve)(jnp.asarray(a), jnp.asarray(b))
    np.testing.assert_allclose(np.asarray(got), np.linalg.solve(a, b), rtol=RTOL * 100,
                               atol=RTOL * 100)


@pytest.mark.skipif(not X64, reason="finite differences need float64")
def test_solve_gradients_match_finite_differences():
    a, b = _rand(5, 2, 11)
    a = a + 3 * np.eye(5)
    check_grads(solve, (jnp.asarray(a), jnp.asarray(b)), order=1, modes=("fwd", "rev"),
                eps=1e-6, atol=1e-6, rtol=1e-6)


def test_sqrt_spd():
    rng = np.random.default_rng(5)
    m = rng.normal(size=(6, 6))
    p = m @ m.T + 0.5 * np.eye(6)
    s, s_inv = (np.asarray(v) for v in sqrt_spd(jnp.asarray(p)))
    np.testing.assert_allclose(s @ s, p, rtol=RTOL * 10, atol=RTOL * 10)
    np.testing.assert_allclose(s @ s_inv, np.eye(6), atol=RTOL * 100)
    np.testing.assert_allclose(s, s.T, atol=RTOL * 10)


def _lapack_targets(fn, *args):
    text = jax.jit(fn).lower(*args).as_text()
    return set(re.findall(r"lapack_\w+", text))


@pytest.mark.skipif(not X64, reason="the solver runs in float64")
def test_planeparallel_uses_no_lapack_call_but_eigh():
    """The hang of CI run 9 (and of the 40-layer benchmark): concurrent batched LAPACK thunks.
    Only eigh may remain (its calls depend on one another), forward and reverse, vmapped."""
    lay = Atmosphere().layers(550.0)
    cols = jax.tree_util.tree_map(lambda x: jnp.stack([x, x]), lay)

    def f(lay, mu0):
        s = pp_solve(lay, mu0=mu0, view_mu=jnp.array([0.5, 1.0]),
                     view_dphi_deg=jnp.array([0.0]), albedo=0.2, nstr=8)
        return jnp.sum(s.toa_up_reflectance) + s.toa_up

    mu0 = jnp.array([0.5, 0.7])
    fwd = _lapack_targets(jax.vmap(f), cols, mu0)
    rev = _lapack_targets(jax.vmap(jax.grad(f)), cols, mu0)
    assert fwd, "expected the eigh custom call in the lowered program"
    for name in fwd | rev:
        assert "syevd" in name, name


@pytest.mark.slow  # 20-95 s: keeps the default run under 15 min on 2 cores (README)
@pytest.mark.parametrize("n", [33])
def test_inverse_and_cholesky_in_a_loop_above_unroll_max(n):
    """Matrices larger than UNROLL_MAX take the fori_loop forms (compile time independent of
    n): same inverse as NumPy with row exchanges needed, same Cholesky factors and gradient as
    the unrolled form."""
    import pmastro._linalg as L

    assert n > L.UNROLL_MAX
    rng = np.random.default_rng(n)
    a = rng.normal(size=(n, n))
    a[0, 0] = 0.0  # the first pivot needs a row exchange
    x = np.asarray(L.inv(jnp.asarray(a)))
    np.testing.assert_allclose(x @ a, np.eye(n), atol=RTOL * 1e3)
    m = rng.normal(size=(n, n))
    p = jnp.asarray(m @ m.T + n * np.eye(n))
    lc, lc_inv = (np.asarray(v) for v in L.cholesky_inv(p))
    np.testing.assert_allclose(lc, np.linalg.cholesky(np.asarray(p)), rtol=RTOL * 100,
                               atol=RTOL * 100)
    np.testing.assert_allclose(lc_inv @ lc, np.eye(n), atol=RTOL * 100)
    loss = lambda q: jnp.sum(jnp.sin(L.cholesky_inv(q)[1]))
    g_loop = np.asarray(jax.grad(loss)(p))
    old = L.UNROLL_MAX
    try:
        L.UNROLL_MAX = 10 * n
        g_unrolled = np.asarray(jax.grad(loss)(p))
    finally:
        L.UNROLL_MAX = old
    np.testing.assert_allclose(g_loop, g_unrolled, rtol=RTOL * 100, atol=RTOL * 100)
