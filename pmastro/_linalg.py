"""Small dense linear algebra without batched LAPACK custom calls.

Why this exists: jaxlib 0.10.x runs the batch of a vmapped LAPACK call (``trsm``, ``getrf``,
``potrf``, ...) on XLA:CPU's intra-op thread pool and blocks the calling pool thread until the
batch is done (``jax::ParallelBatchMap``). When the thunk executor runs as many independent LAPACK
thunks at once as the pool has threads (2 on a 2-core machine), every pool thread waits for work
that no free thread is left to run: the program deadlocks inside ``block_until_ready`` (seen
here with gdb: two threads in ``lapack_dtrsm_ffi -> ParallelBatchMap -> BlockingCounter::Wait``;
``--xla_cpu_multi_thread_eigen=false`` does not help). The plane-parallel solver therefore uses
only the two helpers below, written in plain ``jax.numpy`` (no custom calls), plus
``jnp.linalg.eigh`` calls that depend on one another and so never run concurrently.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def _lu_factor(a):
    """LU with partial pivoting of one (n, n) matrix: packed LU and the row permutation."""
    n = a.shape[-1]
    rows = jnp.arange(n)

    def step(j, carry):
        lu, perm = carry
        col = jnp.where(rows >= j, jnp.abs(lu[:, j]), -1.0)
        p = jnp.argmax(col)
        # swap rows j and p
        rj, rp = lu[j], lu[p]
        lu = lu.at[j].set(rp).at[p].set(rj)
        pj, pp = perm[j], perm[p]
        perm = perm.at[j].set(pp).at[p].set(pj)
        piv = lu[j, j]
        below = rows > j
        mult = jnp.where(below, lu[:, j] / piv, 0.0)
        upd = jnp.where(below[:, None] & (rows > j)[None, :], mult[:, None] * lu[j][None, :], 0.0)
        lu = lu - upd
        lu = lu.at[:, j].set(jnp.where(below, mult, lu[:, j]))
        return lu, perm

    return jax.lax.fori_loop(0, n, step, (a, rows))


def _lu_solve(lu, perm, b, trans: bool):
    """Solve A x = b (or A^T x = b) from the packed factors; b is (n, k)."""
    n = lu.shape[-1]
    rows = jnp.arange(n)
    lower = jnp.where(rows[:, None] > rows[None, :], lu, 0.0) + jnp.eye(n, dtype=lu.dtype)
    upper = jnp.where(rows[:, None] <= rows[None, :], lu, 0.0)

    def fwd(mat, y, unit):  # solve mat y = rhs, mat lower triangular, in place on y
        def body(i, y):
            s = y[i] - jnp.where((rows < i)[:, None], mat[i][:, None] * y, 0.0).sum(0)
            return y.at[i].set(s if unit else s / mat[i, i])
        return jax.lax.fori_loop(0, n, body, y)

    def bwd(mat, y, unit):  # mat upper triangular
        def body(t, y):
            i = n - 1 - t
            s = y[i] - jnp.where((rows > i)[:, None], mat[i][:, None] * y, 0.0).sum(0)
            return y.at[i].set(s if unit else s / mat[i, i])
        return jax.lax.fori_loop(0, n, body, y)

    if not trans:  # P A = L U: A x = b <=> L U x = P b
        y = fwd(lower, b[perm], True)
        return bwd(upper, y, False)
    # A^T x = b <=> U^T L^T P x = b
    y = fwd(upper.T, b, False)
    z = bwd(lower.T, y, True)
    return jnp.zeros_like(z).at[perm].set(z)


def solve(a, b):
    """``a^-1 b`` for one square ``a`` (n, n) and ``b`` (n, k), LU with partial pivoting in
    plain JAX; vmappable, and differentiable in both arguments by implicit differentiation
    (``lax.custom_linear_solve``: the backward pass is one transposed solve, no stored loop)."""
    lu, perm = _lu_factor(jax.lax.stop_gradient(a))
    return jax.lax.custom_linear_solve(
        lambda x: a @ x, b,
        solve=lambda _, rhs: _lu_solve(lu, perm, rhs, False),
        transpose_solve=lambda _, rhs: _lu_solve(lu, perm, rhs, True))


def sqrt_spd(p):
    """Symmetric square root and its inverse of a symmetric positive definite matrix, through
    ``eigh`` (whose derivative needs no further LAPACK call, unlike Cholesky's)."""
    d, q = jnp.linalg.eigh(p)
    d = jnp.maximum(d, jnp.finfo(p.dtype).tiny)
    r = jnp.sqrt(d)
    return (q * r[None, :]) @ q.T, (q / r[None, :]) @ q.T
