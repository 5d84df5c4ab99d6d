"""Cost of a batched ``jnp.linalg.eigh`` on this machine at the plane-parallel solver's sizes
(n = nstr / 2; batches of one wavelength's layers x modes), which implementations JAX offers
on CPU, and a plain-JAX parallel Jacobi method against them.

    python benchmarks/scripts/pp_eigh.py

The Jacobi variant (:func:`jacobi_eigh`, not used by the solver) is the cyclic two-sided method
with the round-robin ("tournament") ordering of Brent & Luk (1985): each of the n - 1 rounds of
a sweep rotates n / 2 disjoint index pairs at once. The pairs are kept at positions (i, n/2 + i),
so a round is elementwise row and column scalings of the whole batch, followed by a fixed
permutation of rows and columns written as static slices (no gather). It runs a fixed number of
sweeps and reports the largest remaining off-diagonal element and eigenvalue error against
``numpy.linalg.eigvalsh``, both relative to the largest eigenvalue.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax._src.lax.linalg import EighImplementation

jax.config.update("jax_enable_x64", True)

from pmastro.bench.planeparallel import _median_time  # noqa: E402


def _tournament(x, h, axis):
    """The round-robin move of the index order [top | bottom] (h each) along ``axis``: position 0
    stays, the others move one place round the table."""
    def sl(a, b):
        return jax.lax.slice_in_dim(x, a, b, axis=axis)
    return jnp.concatenate([sl(0, 1), sl(h, h + 1), sl(1, h - 1), sl(h + 1, 2 * h),
                            sl(h - 1, h)], axis=axis)


def jacobi_eigh(a, sweeps):
    """Eigenvalues and vectors of a batch of symmetric ``a`` (B, n, n), n even, by ``sweeps``
    sweeps of parallel cyclic Jacobi. Returns ``ev`` (B, n), ``v`` (B, n, n) and the rotated
    matrix (whose off-diagonal part is what is left)."""
    n = a.shape[-1]
    h = n // 2
    eye_h = jnp.eye(h, dtype=a.dtype)

    def rnd(carry, _):
        a, v = carry
        app = jnp.sum(a[:, :h, :h] * eye_h, -1)
        aqq = jnp.sum(a[:, h:, h:] * eye_h, -1)
        apq = jnp.sum(a[:, :h, h:] * eye_h, -1)
        nz = apq != 0
        th = (aqq - app) / (2.0 * jnp.where(nz, apq, 1.0))
        # the smaller rotation angle (Rutishauser): t = sign(th) / (|th| + sqrt(th^2 + 1))
        t = jnp.where(nz, jnp.where(th >= 0, 1.0, -1.0) / (jnp.abs(th) + jnp.sqrt(th * th + 1.0)),
                      0.0)
        c = 1.0 / jnp.sqrt(t * t + 1.0)
        s = t * c

        def rot(x, axis):  # (p, q) -> (c p - s q, s p + c q) along axis, pairs (i, h + i)
            cc, ss = (c[:, :, None], s[:, :, None]) if axis == 1 else (c[:, None, :], s[:, None, :])
            p, q = (x[:, :h], x[:, h:]) if axis == 1 else (x[:, :, :h], x[:, :, h:])
            return jnp.concatenate([cc * p - ss * q, ss * p + cc * q], axis=axis)

        a = _tournament(_tournament(rot(rot(a, 1), 2), h, 1), h, 2)
        v = _tournament(rot(v, 2), h, 2)
        return (a, v), None

    v0 = jnp.broadcast_to(jnp.eye(n, dtype=a.dtype), a.shape)
    (a, v), _ = jax.lax.scan(rnd, (a, v0), None, length=sweeps * (n - 1))
    return jnp.sum(a * jnp.eye(n, dtype=a.dtype), -1), v, a


def main():
    rng = np.random.default_rng(0)
    for batch, n in [(320, 4), (640, 8), (1280, 16)]:
        a = rng.random((batch, n, n))
        x = jax.numpy.asarray(a + np.swapaxes(a, 1, 2) + n * np.eye(n))
        row = [f"{batch} x ({n} x {n}):"]
        for impl in (None, EighImplementation.QR, EighImplementation.JACOBI):
            f = jax.jit(lambda y, impl=impl: jax.lax.linalg.eigh(
                y, implementation=impl, symmetrize_input=False))
            try:
                s = _median_time(f, (x,), 20)
                row.append(f"{impl.name if impl else 'default'} {1e6 * s / batch:.2f} us each")
            except NotImplementedError as e:
                row.append(f"{impl.name}: {e}")
        print("  ".join(row), flush=True)
        ref = np.linalg.eigvalsh(np.asarray(x))
        scale = np.max(np.abs(ref))
        for sweeps in (4, 5, 6, 8):
            f = jax.jit(lambda y, sweeps=sweeps: jacobi_eigh(y, sweeps))
            ev, _, rest = (np.asarray(r) for r in f(x))
            off = np.max(np.abs(rest - rest * np.eye(n))) / scale
            err = np.max(np.abs(np.sort(ev, axis=1) - ref)) / scale
            us = 1e6 * _median_time(f, (x,), 20) / batch
            print(f"    plain-JAX Jacobi, {sweeps} sweeps: {us:.2f} us "
                  f"each; off-diagonal left {off:.1e}, eigenvalue error {err:.1e}", flush=True)


if __name__ == "__main__":
    main()
