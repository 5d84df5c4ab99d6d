"""Shared-geometry 40-layer batch, 8 wavelengths: seconds per wavelength with 1, 2, 8, 16 solar
cosines sharing its layers (what is solved once per wavelength against what is solved per mu0),
median of 7. Run under `taskset -c 0` for one core.

    taskset -c 0 python benchmarks/scripts/pp_mu0_share.py 16
"""

import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)

from pmastro.bench.planeparallel import _forty_layers, shared_inputs_40  # noqa: E402


def main(nstr):
    xs, _, alb = shared_inputs_40()
    per_mu0 = jax.vmap(_forty_layers(nstr), in_axes=(None, 0, None))
    g = jax.jit(lambda x, m, a: jax.lax.map(lambda t: per_mu0(t[0], m, t[1]), (x, a)))
    for k in (1, 2, 8, 16):
        m = jnp.linspace(0.2, 0.9, k)
        jax.block_until_ready(g(xs, m, alb))
        ts = []
        for _ in range(7):
            t0 = time.perf_counter()
            jax.block_until_ready(g(xs, m, alb))
            ts.append(time.perf_counter() - t0)
        print(f"nstr {nstr}, {k} mu0: {np.median(ts) / 8:.3e} s per wavelength", flush=True)


if __name__ == "__main__":
    main(int(sys.argv[1]))
