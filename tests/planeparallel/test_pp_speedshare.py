"""Sharing work across solar geometries: a vmap over mu0 with shared layers must give the
per-mu0 results, and must not batch the mu0-independent factorizations over mu0."""

import jax
import jax.extend
import jax.numpy as jnp
import numpy as np
import pytest

from pmastro.planeparallel import Atmosphere, solve

pytestmark = pytest.mark.skipif(not jax.config.jax_enable_x64,
                                reason="the 1e-12 comparison needs float64")

VIEW = dict(view_mu=jnp.array([0.2, 0.6, 1.0]), view_dphi_deg=jnp.array([0.0, 90.0, 180.0]))
NSTR = 8
B = 7  # batch size of the mu0 vmap: divides none of L = 40, n_modes = 8, N = 4


def _solve(lay, mu0, albedo):
    return solve(lay, mu0=mu0, albedo=albedo, nstr=NSTR, **VIEW)


@pytest.mark.slow  # 20-95 s: keeps the default run under 15 min on 2 cores (README)
def test_vmap_over_mu0_equals_single_solves():
    """Earth-like 40 layers (thin conservative Rayleigh layers at the top: the case where the
    block elimination was ill conditioned), grazing to overhead sun."""
    lay = Atmosphere().layers(550.0)
    mu0s = jnp.array([0.02, 0.15, 0.3, 0.5, 0.7, 0.9, 1.0])
    batched = jax.jit(jax.vmap(_solve, in_axes=(None, 0, None)))(lay, mu0s, jnp.array(0.3))
    single = jax.jit(_solve)
    for i, m in enumerate(mu0s):
        one = single(lay, m, jnp.array(0.3))
        for name in one.__dataclass_fields__:
            ref = getattr(one, name)
            if ref is None:
                continue
            got = np.asarray(getattr(batched, name))[i]
            ref = np.asarray(ref)
            scale = max(float(np.max(np.abs(ref))), 1e-300)
            np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-12 * scale,
                                       err_msg=f"{name} at mu0={float(m)}")


def _eqns(jaxpr):
    """All equations of a jaxpr and of every jaxpr nested in it (jit, scan, custom rules)."""
    for eqn in jaxpr.eqns:
        yield eqn
        for p in eqn.params.values():
            subs = p if isinstance(p, (list, tuple)) else (p,)
            for sub in subs:
                if isinstance(sub, jax.extend.core.ClosedJaxpr):
                    yield from _eqns(sub.jaxpr)
                elif isinstance(sub, jax.extend.core.Jaxpr):
                    yield from _eqns(sub)


def _factorization_shapes(fn, *args):
    """Operand shapes of the eigensolver and of the pivot searches of the Gauss-Jordan
    eliminations (block-tridiagonal factor and block inverses)."""
    jaxpr = jax.make_jaxpr(fn)(*args).jaxpr
    eig, piv = [], []
    for eqn in _eqns(jaxpr):
        if eqn.primitive.name == "eigh":
            eig.append(tuple(eqn.invars[0].aval.shape))
        elif eqn.primitive.name == "argmax":
            piv.append(tuple(eqn.invars[0].aval.shape))
    return eig, piv


def test_mu0_batch_does_not_batch_the_factorizations():
    lay = Atmosphere().layers(550.0)
    mu0s = jnp.linspace(0.2, 0.9, B)
    eig, piv = _factorization_shapes(jax.vmap(_solve, in_axes=(None, 0, None)), lay, mu0s,
                                     jnp.array(0.3))
    n_layers, n_modes, n_half = lay.n_layers, NSTR, NSTR // 2
    assert eig, "no eigh in the program"
    assert piv, "no pivoted elimination in the program"
    for shape in eig:  # one eigenproblem per (mode, layer), none per mu0
        assert B not in shape, shape
        assert int(np.prod(shape)) == n_modes * n_layers * n_half * n_half, shape
    for shape in piv:
        assert B not in shape, shape

    # the check can fail: a batch over columns (layers not shared) batches them
    cols = jax.tree_util.tree_map(lambda x: jnp.stack([x] * B), lay)
    eig_c, piv_c = _factorization_shapes(jax.vmap(_solve, in_axes=(0, 0, None)), cols, mu0s,
                                         jnp.array(0.3))
    assert eig_c and all(B in s for s in eig_c), eig_c
    assert piv_c and all(B in s for s in piv_c), piv_c


def test_inverse_cholesky_and_block_solve_against_numpy():
    """The plain-JAX pieces the shared factorisation is built from: pivoted Gauss-Jordan
    inverse (with its custom derivative), Cholesky with L^-1, and the block-tridiagonal solve
    (forward, transposed, derivatives) against dense NumPy."""
    from jax.test_util import check_grads

    from pmastro._linalg import cholesky_inv, inv
    from pmastro.planeparallel import _solver as S

    rng = np.random.default_rng(7)
    # (jitted: eagerly, each of the unrolled eliminations' ops would be compiled on its own)
    inv_j, chol_j = jax.jit(inv), jax.jit(cholesky_inv)
    a = np.array([[0.0, 2.0, 1.0], [1.0, 1e-12, 3.0], [4.0, 1.0, 0.0]])  # needs row exchanges
    np.testing.assert_allclose(np.asarray(inv_j(jnp.asarray(a))) @ a, np.eye(3), atol=1e-14)
    m = rng.normal(size=(9, 9))
    np.testing.assert_allclose(np.asarray(inv_j(jnp.asarray(m))), np.linalg.inv(m), rtol=1e-10,
                               atol=1e-12)
    check_grads(inv_j, (jnp.asarray(m + 4 * np.eye(9)),), order=1, modes=("fwd", "rev"),
                eps=1e-6, atol=1e-6, rtol=1e-6)
    p = m @ m.T + 0.5 * np.eye(9)
    lc, lc_inv = (np.asarray(x) for x in chol_j(jnp.asarray(p)))
    np.testing.assert_allclose(lc, np.linalg.cholesky(p), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(lc_inv @ lc, np.eye(9), atol=1e-12)

    n_layers, n = 5, 3
    lt = jnp.asarray(rng.normal(size=(n_layers, n, 2 * n)))
    ub = jnp.asarray(rng.normal(size=(n_layers, n, 2 * n)))
    di = jnp.asarray(rng.normal(size=(n_layers, 2 * n, 2 * n)) + 4 * np.eye(2 * n))
    rhs = jnp.asarray(rng.normal(size=(n_layers, 2 * n, 2)))
    b = 2 * n
    dense = np.zeros((n_layers * b, n_layers * b))
    for r in range(n_layers):
        dense[r * b:(r + 1) * b, r * b:(r + 1) * b] = di[r]
        if r > 0:
            dense[r * b:r * b + n, (r - 1) * b:r * b] = lt[r]
        if r < n_layers - 1:
            dense[r * b + n:(r + 1) * b, (r + 1) * b:(r + 2) * b] = ub[r]
    flat = np.asarray(rhs).reshape(-1, 2)
    fac = jax.jit(S._block_tridiag_factor)(lt, di, ub)
    apply_j, apply_t_j = jax.jit(S._block_tridiag_apply), jax.jit(S._block_tridiag_apply_t)
    np.testing.assert_allclose(np.asarray(apply_j(fac, rhs)).reshape(-1, 2),
                               np.linalg.solve(dense, flat), rtol=1e-12, atol=1e-13)
    np.testing.assert_allclose(np.asarray(apply_t_j(fac, rhs)).reshape(-1, 2),
                               np.linalg.solve(dense.T, flat), rtol=1e-12, atol=1e-13)
    def two_rhs(*x):
        x = [jnp.asarray(v) for v in x]
        return S._block_tridiag_solve(*x, x[-1] ** 2)

    check_grads(jax.jit(two_rhs), (lt, di, ub, rhs), order=1, modes=("fwd", "rev"), eps=1e-6,
                atol=1e-6, rtol=1e-6)
