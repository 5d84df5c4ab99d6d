"""Cost and image error of the single-scattering light cache by resolution on nebula-shell,
built corner by corner (a shadow march per corner) and from one bundle of rays.

    taskset -c 0 python benchmarks/scripts/light_cache_cost.py [--sizes 32,48,64,96,128]

The report's 32 x 32 nebula-shell (g = 0.6, the star at the centre of the box),
SingleScattering(256 nodes), 16 rays per pixel, caches of R^3 cells: the seconds of one
compiled ``prepare`` (the cache build) and the rendered image's relative L2 against the
report's reference, for
- "march 2R": each corner marched to the star with max(32, 2R) steps (as ``auto`` builds it;
  (R + 1)^3 x 2R samples, ~R^4),
- "march 64": the same with ``SingleScattering``'s default shadow, RayMarching(64),
- "bundle": one bundle of rays for all corners (``pmastro/integrators/_lightcache.py``,
  ~6 R^3 samples; the default for a point light inside the box).
Float64; the builds alternate within each R. ``--sun X,Y,Z``: the same grid lit by a
directional light instead of the star (4 rays per pixel; the reference is a render without a
cache, 512-step shadow marches at every node).
"""

import argparse
import time

import jax

jax.config.update("jax_enable_x64", True)

from pmastro.bench import report  # noqa: E402
from pmastro.integrators import SingleScattering  # noqa: E402
from pmastro.integrators import _deterministic as D  # noqa: E402
from pmastro.render import render  # noqa: E402
from pmastro.transmittance import RayMarching  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", default="32,48,64,96,128")
    ap.add_argument("--sun", default=None)
    a = ap.parse_args()
    scene, cam = report._scene_camera("shell-single")
    spp = 16
    if a.sun:
        from pmastro.lights import DirectionalLight
        from pmastro.scene import Scene

        scene = Scene(scene.medium, DirectionalLight([float(v) for v in a.sun.split(",")], 1.0))
        spp = 4
        ref = render(scene, cam, SingleScattering(256, light_cache=None,
                                                  shadow=RayMarching(512)), spp=spp,
                     key=jax.random.key(2))
    else:
        ref = report.references()["shell-single"][0]
    print("| cache R | build | prepare s | rel L2 |\n|---|---|---|---|")
    for lc in (int(x) for x in a.sizes.split(",")):
        for name, bundle, steps in (("march 2R", False, max(32, 2 * lc)),
                                    ("march 64", False, 64), ("bundle", True, 64)):
            D.CACHE_BUNDLE = "always" if bundle else "never"
            integ = SingleScattering(256, light_cache=lc, shadow=RayMarching(steps))
            f = jax.jit(lambda s, integ=integ: integ.prepare(s))
            jax.block_until_ready(f(scene))
            t0 = time.perf_counter()
            p = jax.block_until_ready(f(scene))
            tp = time.perf_counter() - t0
            img = render(scene, cam, integ, spp=spp, key=jax.random.key(2),
                         focus=None if a.sun else "lights", prepared=p)
            print(f"| {lc} | {name} | {tp:.3f} | {report.rel_l2(img, ref):.3e} |", flush=True)
    D.CACHE_BUNDLE = "grids"


if __name__ == "__main__":
    main()
