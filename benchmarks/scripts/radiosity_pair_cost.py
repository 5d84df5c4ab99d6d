"""Seconds of one compiled radiosity ``prepare`` (the factors' build and the solve) against
the pairs of cells it builds, on the report's isotropic nebula-shell.

    taskset -c 0 python benchmarks/scripts/radiosity_pair_cost.py [--cells 8,12,16,24]

``VolumetricRadiosity(cells=c, num_steps=8 c)`` as ``method="auto"``'s ladder makes it, timed
through ``auto._Pilot.prepare`` (compilation excluded, a second run). ``pair_count`` is c^6
for all pairs and 216 c^3 + (c/2)^6 coarse-to-fine (used above 16^3 by default): the cost
model ``auto`` uses to predict a rung across the change of scheme. Float64.
"""

import argparse
import time

import jax

jax.config.update("jax_enable_x64", True)

from pmastro import auto  # noqa: E402
from pmastro.bench.report import _scene_camera  # noqa: E402
from pmastro.integrators._radiosity import VolumetricRadiosity  # noqa: E402


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--cells", default="8,12,16,24")
    a = p.parse_args()
    scene, cam = _scene_camera("shell-iso-multi")[:2]
    pilot = auto._Pilot(scene, cam, jax.random.key(0))
    print("| cells | scheme | pairs | prepare s | s per million pairs | wall s (with compile) |")
    print("| --- | --- | --- | --- | --- | --- |")
    for c in (int(x) for x in a.cells.split(",")):
        v = VolumetricRadiosity(cells=c, num_steps=8 * c)
        t0 = time.perf_counter()
        _, s = pilot.prepare(v)
        wall = time.perf_counter() - t0
        print(f"| {c}^3 | {'coarse-to-fine' if v.two_level else 'all pairs'} | "
              f"{v.pair_count:.3g} | {s:.3g} | {s / v.pair_count * 1e6:.3g} | {wall:.3g} |",
              flush=True)


if __name__ == "__main__":
    main()
