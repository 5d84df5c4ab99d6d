"""Peak memory and time of ``jax.grad`` of an image loss w.r.t. a 128^3 density grid at
256x256 pixels (single scattering, checkpointed pixels), in a fresh process.

``python -m pmastro.bench.gradmem [--n 128] [--res 256] [--steps 64]`` prints one JSON line.
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import time


def main(argv=None) -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--n", type=int, default=128)
    p.add_argument("--res", type=int, default=256)
    p.add_argument("--steps", type=int, default=64)
    p.add_argument("--no-checkpoint", action="store_true")
    a = p.parse_args(argv)
    import jax
    import jax.numpy as jnp
    import numpy as np

    from .. import media, phase
    from ..camera import Perspective
    from ..integrators import SingleScattering
    from ..lights import PointLight
    from ..render import render_image
    from ..scene import Scene

    rng = np.random.default_rng(0)
    c = (np.arange(a.n) + 0.5) / a.n * 2 - 1
    z, y, x = np.meshgrid(c, c, c, indexing="ij")
    r = np.sqrt(x**2 + y**2 + z**2)
    dens = np.exp(-0.5 * ((r - 0.6) / 0.08) ** 2) * (1 + 0.3 * rng.random((a.n,) * 3))
    dens = jnp.asarray(dens / dens.max(), jnp.float32)
    cam = Perspective([0, 0, 4.0], [0, 0, 0.0], [0, 1, 0], 30.0, a.res, a.res)
    integ = SingleScattering(a.steps, light_cache=64)
    light = PointLight([0, 0, 0.0], 10.0)

    def image(d):
        g = media.Grid(d, [[-1.0] * 3, [1.0] * 3], sigma_t=8.0, albedo=0.8,
                       phase=phase.HenyeyGreenstein(0.6))
        return render_image(Scene(g, light), cam, integ, checkpoint=not a.no_checkpoint)

    target = jax.jit(image)(dens * 0.9)
    loss = jax.jit(jax.value_and_grad(lambda d: jnp.mean((image(d) - target) ** 2)))
    base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    t0 = time.perf_counter()
    val, g = loss(dens)
    g.block_until_ready()
    t_first = time.perf_counter() - t0
    t0 = time.perf_counter()
    val, g = loss(dens)
    g.block_until_ready()
    t = time.perf_counter() - t0
    t0 = time.perf_counter()
    jax.jit(image)(dens).block_until_ready()
    t0 = time.perf_counter()
    jax.jit(image)(dens).block_until_ready()
    t_fwd = time.perf_counter() - t0
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(json.dumps({"grid": a.n, "res": a.res, "steps": a.steps,
                      "checkpoint": not a.no_checkpoint, "grad_s": t, "grad_first_call_s": t_first,
                      "forward_s": t_fwd, "peak_rss_MB": peak, "rss_before_grad_MB": base,
                      "grad_finite": bool(np.all(np.isfinite(np.asarray(g)))),
                      "grad_nonzero": int(np.count_nonzero(np.asarray(g)))}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
