"""Cost of a batched ``jnp.linalg.eigh`` on this machine at the plane-parallel solver's sizes
(n = nstr / 2; batches of one wavelength's layers x modes), and which implementations JAX offers
on CPU.

    python benchmarks/scripts/pp_eigh.py
"""

from __future__ import annotations

import time

import jax
import numpy as np
from jax._src.lax.linalg import EighImplementation

jax.config.update("jax_enable_x64", True)


def _median_s(fn, x, reps=20):
    jax.block_until_ready(fn(x))
    ts = []
    for _ in range(reps):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(x))
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts))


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
                s = _median_s(f, x)
                row.append(f"{impl.name if impl else 'default'} {1e6 * s / batch:.2f} us each")
            except NotImplementedError as e:
                row.append(f"{impl.name}: {e}")
        print("  ".join(row), flush=True)


if __name__ == "__main__":
    main()
