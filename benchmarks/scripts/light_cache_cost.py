"""Cost and image error of the single-scattering light cache by resolution on nebula-shell.

    taskset -c 0 python benchmarks/scripts/light_cache_cost.py

The report's 32 x 32 nebula-shell (g = 0.6), SingleScattering(256 nodes, shadow march of
max(32, 2R) steps as ``auto`` builds it), 16 rays per pixel, caches R = 32, 48, 64, 96, 128:
the seconds of one compiled ``prepare`` (the cache build, ~R^4: (R + 1)^3 corners x 2R steps)
and the rendered image's relative L2 against the report's reference. Float64.
"""

import time

import jax

jax.config.update("jax_enable_x64", True)

from pmastro.bench import report  # noqa: E402
from pmastro.integrators import SingleScattering  # noqa: E402
from pmastro.render import render  # noqa: E402
from pmastro.transmittance import RayMarching  # noqa: E402


def main():
    scene, cam = report._scene_camera("shell-single")
    ref = report.references()["shell-single"][0]
    print("| cache R | prepare s | rel L2 |\n|---|---|---|")
    for lc in (32, 48, 64, 96, 128):
        integ = SingleScattering(256, light_cache=lc, shadow=RayMarching(max(32, 2 * lc)))
        f = jax.jit(lambda s, integ=integ: integ.prepare(s))
        jax.block_until_ready(f(scene))
        t0 = time.perf_counter()
        p = jax.block_until_ready(f(scene))
        tp = time.perf_counter() - t0
        img = render(scene, cam, integ, spp=16, key=jax.random.key(2), focus="lights",
                     prepared=p)
        print(f"| {lc} | {tp:.2f} | {report.rel_l2(img, ref):.3e} |", flush=True)


if __name__ == "__main__":
    main()
