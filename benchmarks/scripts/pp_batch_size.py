"""Shared-geometry 40-layer batch (8 wavelengths x 8 mu0), seconds per solve with lax.map over
the wavelengths in groups (batch_size 1, 2, 4) and vmap over all of them (0), 7 interleaved
rounds. Run under `taskset -c 0` for one core.

    taskset -c 0 python benchmarks/scripts/pp_batch_size.py 16 1,2,4,0
"""

import sys
import time

import jax
import numpy as np

jax.config.update("jax_enable_x64", True)

from pmastro.bench.planeparallel import _forty_layers, shared_inputs_40  # noqa: E402


def main(nstr, sizes):
    xs, mu0s, alb = shared_inputs_40()
    per_mu0 = jax.vmap(_forty_layers(nstr), in_axes=(None, 0, None))
    fs = {}
    for b in sizes:
        if b == 0:
            fs[b] = jax.jit(jax.vmap(per_mu0, in_axes=(0, None, 0)))
        else:
            fs[b] = jax.jit(lambda x, m, a, b=b: jax.lax.map(
                lambda t: per_mu0(t[0], m, t[1]), (x, a), batch_size=b if b > 1 else None))
        jax.block_until_ready(fs[b](xs, mu0s, alb))
    res = {b: [] for b in sizes}
    for _ in range(7):
        for b in sizes:
            t0 = time.perf_counter()
            jax.block_until_ready(fs[b](xs, mu0s, alb))
            res[b].append(time.perf_counter() - t0)
    for b in sizes:
        print(f"nstr {nstr} batch_size {b}: {np.median(res[b]) / 64:.3e} s per solve")


if __name__ == "__main__":
    main(int(sys.argv[1]), [int(s) for s in sys.argv[2].split(",")])
