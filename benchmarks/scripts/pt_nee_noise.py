"""Noise of the path tracer's two next-event estimates on the report's homogeneous cube (star
at the centre of the gas), orders >= 2 (``min_order=2``; the single scattering is the
deterministic reference's), on the 32 x 32 Mitsuba camera.

    taskset -c 0 python benchmarks/scripts/pt_nee_noise.py [--nee vertex,segment] [--spp 64]
        [--passes 8] [--seeds 300,400] [--x64]

For each estimate and seed: ``passes`` renders of ``spp`` samples per pixel, their mean's
relative L2 noise (the passes' standard errors), the share of the squared noise in the 4
noisiest pixels (fireflies) and the seconds of the passes (compilation excluded). float32
unless ``--x64``.
"""

import argparse
import time

import jax
import numpy as np


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--nee", default="vertex,segment")
    ap.add_argument("--spp", type=int, default=64)
    ap.add_argument("--passes", type=int, default=8)
    ap.add_argument("--seeds", default="300,400")
    ap.add_argument("--x64", action="store_true")
    a = ap.parse_args()
    if a.x64:
        jax.config.update("jax_enable_x64", True)
    from pmastro.bench.report import homog_scene, mitsuba_camera
    from pmastro.integrators import PathTracer
    from pmastro.render import render

    scene, cam = homog_scene(), mitsuba_camera()
    print("| nee | seed | seconds | image sum | rel L2 noise | noise share of 4 pixels |")
    print("| --- | --- | --- | --- | --- | --- |")
    for seed in (int(x) for x in a.seeds.split(",")):
        for nee in a.nee.split(","):
            integ = PathTracer(64, nee=nee, min_order=2)
            render(scene, cam, integ, spp=1, key=jax.random.key(0))
            t = time.perf_counter()
            img = np.stack([render(scene, cam, integ, spp=a.spp, key=jax.random.key(seed + p))
                            for p in range(a.passes)])[..., 0].astype(float)
            dt = time.perf_counter() - t
            m = img.mean(0)
            se2 = (img.var(0, ddof=1) / a.passes).ravel()
            top = np.sort(se2)[::-1][:4].sum() / se2.sum()
            print(f"| {nee} | {seed} | {dt:.1f} | {m.sum():.4g} | "
                  f"{np.sqrt(se2.sum()) / np.linalg.norm(m):.3f} | {top:.2f} |", flush=True)


if __name__ == "__main__":
    main()
