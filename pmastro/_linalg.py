"""Small dense linear algebra without batched LAPACK custom calls.

Why this exists: jaxlib 0.10.x runs the batch of a vmapped LAPACK call (``trsm``, ``getrf``,
``potrf``, ...) on XLA:CPU's intra-op thread pool and blocks the calling pool thread until the
batch is done (``jax::ParallelBatchMap``). When the thunk executor runs as many independent LAPACK
thunks at once as the pool has threads (2 on a 2-core machine), every pool thread waits for work
that no free thread is left to run: the program deadlocks inside ``block_until_ready`` (seen
here with gdb: two threads in ``lapack_dtrsm_ffi -> ParallelBatchMap -> BlockingCounter::Wait``;
``--xla_cpu_multi_thread_eigen=false`` does not help). Within one program the plane-parallel
solver therefore uses only the two helpers below, written in plain ``jax.numpy`` (no custom
calls), plus ``jnp.linalg.eigh`` calls that depend on one another and so never run
concurrently. Several devices sharing one host pool (forced CPU host devices) still ran four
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
