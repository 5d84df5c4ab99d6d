"""The first run of a compiled pilot program against the next five (milliseconds), on 64
pixels of the report sky, for a few rungs of auto's single-scattering ladders: why
``auto._Pilot`` times a short call on its second run. Then the seconds of auto's full-image
preview (1024 pixels, 4 shadow nodes, 1 ray) at 8 and at 32 camera nodes, twice each.

    python benchmarks/scripts/pilot_first_run.py
"""

import time

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)

from pmastro import auto  # noqa: E402
from pmastro.bench import report  # noqa: E402
from pmastro.integrators import SingleScattering  # noqa: E402
from pmastro.render import pixel_radiance  # noqa: E402
from pmastro.transmittance import GaussLegendre  # noqa: E402


def main():
    scene, cam = report._scene_camera("sky")
    rows = np.arange(64) % 32
    cols = (np.arange(64) * 7) % 32
    print("nodes shadow spp | runs 1..6 (ms)")
    for steps, sh, spp in [(8, 4, 1), (8, 6, 1), (16, 6, 1), (16, 8, 4), (32, 12, 4),
                           (64, 16, 16)]:
        integ = SingleScattering(steps, sampling="adaptive", shadow=GaussLegendre(sh))

        def f(rows, cols, key, integ=integ, spp=spp):
            ks = jax.random.split(key, rows.shape[0])
            return jax.vmap(lambda r, c, k: pixel_radiance(scene, cam, integ, None, r, c, k,
                                                           spp, None))(rows, cols, ks)

        args = (jnp.asarray(rows), jnp.asarray(cols), jax.random.key(0))
        comp = jax.jit(f).lower(*args).compile()
        ts = []
        for _ in range(6):
            t = time.perf_counter()
            jax.block_until_ready(comp(*args))
            ts.append(time.perf_counter() - t)
        print(f"{steps} {sh} {spp} | " + " ".join(f"{x * 1e3:.2f}" for x in ts))
    rr, cc = (x.ravel() for x in np.meshgrid(np.arange(cam.height), np.arange(cam.width),
                                             indexing="ij"))
    for _ in range(2):
        for steps in (8, 32):
            p = auto._Pilot(scene, cam, jax.random.key(0))
            integ = SingleScattering(steps, sampling="adaptive", shadow=GaussLegendre(4))
            print(f"preview at {steps} nodes: {p.pixels(integ, 1, rr, cc)[1]:.4f} s")


if __name__ == "__main__":
    main()
