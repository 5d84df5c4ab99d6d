"""Small dense linear algebra without batched LAPACK custom calls.

Why this exists: jaxlib 0.10.x runs the batch of a vmapped LAPACK call (``trsm``, ``getrf``,
``potrf``, ...) on XLA:CPU's intra-op thread pool and blocks the calling pool thread until the
batch is done (``jax::ParallelBatchMap``). When the thunk executor runs as many independent LAPACK
thunks at once as the pool has threads (2 on a 2-core machine), every pool thread waits for work
that no free thread is left to run: the program deadlocks inside ``block_until_ready`` (seen
here with gdb: two threads in ``lapack_dtrsm_ffi -> ParallelBatchMap -> BlockingCounter::Wait``;
``--xla_cpu_multi_thread_eigen=false`` does not help). Within one program the plane-parallel
solver therefore uses only the helpers below, written in plain ``jax.numpy`` (no custom
calls: ``inv`` and ``cholesky_inv``; ``solve`` and ``sqrt_spd`` are kept for other callers),
plus one batched ``jnp.linalg.eigh`` call (a single custom call, so none runs concurrently
with another). Several devices sharing one host pool (forced CPU host devices) still ran four
``dsyevd`` at once and hung the same way, so pyproject.toml also pins jax below 0.10 (the path
exists from 0.10.0 and is compiled out of open-source builds from 0.11.1).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def _gauss_jordan(a, b):
    """``a^-1 b`` by Gauss-Jordan elimination with partial pivoting on ``[a | b]``: one loop of
    n steps (a separate LU and two triangular sweeps cost 3n steps, and XLA's per-iteration
    overhead dominates at these sizes: measured 4x slower at n = 16, 2x at n = 32)."""
    n = a.shape[-1]
    rows = jnp.arange(n)
    m = jnp.concatenate([a, b], axis=-1)

    def step(j, m):
        p = jnp.argmax(jnp.where(rows >= j, jnp.abs(m[:, j]), -1.0))
        rj, rp = m[j], m[p]
        m = m.at[j].set(rp).at[p].set(rj)
        piv = m[j] / m[j, j]
        f = jnp.where(rows == j, 0.0, m[:, j])
        return (m - f[:, None] * piv[None, :]).at[j].set(piv)

    return jax.lax.fori_loop(0, n, step, m)[:, n:]


def solve(a, b):
    """``a^-1 b`` for one square ``a`` (n, n) and ``b`` (n, k): Gauss-Jordan with partial
    pivoting in plain JAX; vmappable, and differentiable in both arguments by implicit
    differentiation (``lax.custom_linear_solve``: the backward pass is one solve with ``a^T``,
    nothing stored per elimination step)."""
    a0 = jax.lax.stop_gradient(a)
    return jax.lax.custom_linear_solve(
        lambda x: a @ x, b,
        solve=lambda _, rhs: _gauss_jordan(a0, rhs),
        transpose_solve=lambda _, rhs: _gauss_jordan(a0.T, rhs))


def sqrt_spd(p):
    """Symmetric square root and its inverse of a symmetric positive definite matrix, through
    ``eigh`` (whose derivative needs no further LAPACK call, unlike Cholesky's)."""
    d, q = jnp.linalg.eigh(p)
    d = jnp.maximum(d, jnp.finfo(p.dtype).tiny)
    r = jnp.sqrt(d)
    return (q * r[None, :]) @ q.T, (q / r[None, :]) @ q.T


# Matrices up to this size are eliminated by unrolled steps, larger ones in a loop. Measured
# (benchmarks/scripts/pp_compile.py, 2026-12-18): one HG layer, nstr 128 (n = 64): unrolled,
# 25 s to compile and 0.47 s per solve; in a loop 5 s and 0.65 s. At 40 layers, nstr 64
# (n = 32): 17 s / 1.0 s unrolled, 8.5 s / 1.3 s in a loop, so n = 32 stays unrolled (batched
# work at 64 streams keeps its speed).
UNROLL_MAX = 32


def _gj_inverse_loop(a):
    """``a^-1`` as :func:`_gj_inverse` but in a ``fori_loop`` over the columns, on the full
    (n, 2n) matrix (for n > ``UNROLL_MAX``, where unrolled steps make the compile time grow
    with n; see there)."""
    n = a.shape[-1]
    dt = a.dtype
    rows = jnp.arange(n)
    eye = jnp.eye(n, dtype=dt)
    m0 = jnp.concatenate([a, eye], axis=-1)

    def step(j, m):
        col = jax.lax.dynamic_slice_in_dim(m, j, 1, axis=1)[:, 0]
        ep = (rows == jnp.argmax(jnp.where(rows >= j, jnp.abs(col), -1.0))).astype(dt)
        ej = (rows == j).astype(dt)
        row_p = jnp.sum(ep[:, None] * m, axis=0)
        row_j = jnp.sum(ej[:, None] * m, axis=0)
        m = m + (ej - ep)[:, None] * (row_p - row_j)[None, :]  # exchange rows j and p
        piv = row_p / jnp.sum(ep * col)
        f = jnp.where(rows == j, 0.0, jax.lax.dynamic_slice_in_dim(m, j, 1, axis=1)[:, 0])
        return m - f[:, None] * piv[None, :] + ej[:, None] * (piv - row_p)[None, :]

    return jax.lax.fori_loop(0, n, step, m0)[:, n:]


def _gj_inverse(a):
    """``a^-1`` by Gauss-Jordan elimination with partial pivoting on ``[a | I]``, unrolled (n is
    static and small) and without dynamic indexing: the pivot row is selected and exchanged by
    one-hot masks (dense, fusible ops; XLA:CPU's gathers/scatters and loop iterations cost more
    than the arithmetic at these sizes). The eliminated leading column is dropped after each
    step, so the working matrix shrinks from (n, 2n) to (n, n)."""
    n = a.shape[-1]
    if n > UNROLL_MAX:
        return _gj_inverse_loop(a)
    dt = a.dtype
    rows = jnp.arange(n)
    eye = jnp.eye(n, dtype=dt)
    m = jnp.concatenate([a, eye], axis=-1)
    for j in range(n):
        col = m[:, 0]
        ep = (rows == jnp.argmax(jnp.where(rows >= j, jnp.abs(col), -1.0))).astype(dt)
        row_p = jnp.sum(ep[:, None] * m, axis=0)
        ej = eye[j]
        m = m + (ej - ep)[:, None] * (row_p - m[j])[None, :]  # exchange rows j and p
        piv = row_p[1:] / row_p[0]
        m = m[:, 1:] - (m[:, 0] - ej)[:, None] * piv[None, :]
    return m


@jax.custom_jvp
def inv(a):
    """``a^-1`` of one square matrix (plain JAX Gauss-Jordan, partial pivoting; vmappable).
    Derivative ``d(a^-1) = -a^-1 da a^-1``: matrix products only, in both modes."""
    return _gj_inverse(a)


@inv.defjvp
def _inv_jvp(primals, tangents):
    (a,), (da,) = primals, tangents
    ai = inv(a)
    return ai, -(ai @ da) @ ai


def cholesky_inv(p):
    """Cholesky factor ``L`` (``p = L L^T``, L lower triangular) and ``L^-1`` of a symmetric
    positive definite ``p`` (n, n), in plain JAX: elimination without pivoting on ``[p | I]``
    (the row operations are ``L^-1``, so the result is ``[L^T | L^-1]``), unrolled over the
    static n (a ``fori_loop`` above ``UNROLL_MAX``); differentiable by ordinary autodiff (no
    custom call in either direction)."""
    n = p.shape[-1]
    dt = p.dtype
    eye = jnp.eye(n, dtype=dt)
    rows = jnp.arange(n)
    m = jnp.concatenate([p, eye], axis=-1)
    if n > UNROLL_MAX:  # in a loop (see UNROLL_MAX)
        def step(j, m):
            ej = (rows == j).astype(dt)
            mj = jnp.sum(ej[:, None] * m, axis=0)
            d = jnp.sqrt(jax.lax.dynamic_slice_in_dim(mj, j, 1)[0])
            row = mj / d
            colj = jax.lax.dynamic_slice_in_dim(m, j, 1, axis=1)[:, 0]
            below = jnp.where(rows > j, colj, 0.0) / d
            return m - below[:, None] * row[None, :] + ej[:, None] * (row - mj)[None, :]

        m = jax.lax.fori_loop(0, n, step, m)
        return jnp.triu(m[:, :n]).T, jnp.tril(m[:, n:])
    for j in range(n):
        d = jnp.sqrt(m[j, j])
        row = m[j] / d
        below = jnp.where(rows > j, m[:, j], 0.0) / d
        m = m - below[:, None] * row[None, :] + eye[j][:, None] * (row - m[j])[None, :]
    return jnp.triu(m[:, :n]).T, jnp.tril(m[:, n:])
