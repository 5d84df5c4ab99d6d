"""Why ``render.focus_of`` skips a point light in an empty cavity (nebula-shell).

Prints the density round the report's nebula-shell star, and the error of the 16 pixels next to
the star, as a share of the whole image's rel L2 against the report reference
(benchmarks/refs/shell_single_32_v2.npz), for n x n sub-pixel rays on the midpoint grid and
graded toward the star, at 128 and 512 uniform camera nodes (light cache 96^3).

    python benchmarks/scripts/focus_cavity.py
"""

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)

from pmastro.bench import report  # noqa: E402
from pmastro.integrators import SingleScattering  # noqa: E402
from pmastro.render import _focus_pixels, near_focus  # noqa: E402
from pmastro.transmittance import RayMarching  # noqa: E402


def main():
    ref = report.references()["shell-single"][0]
    scene, cam = report._scene_camera("shell-single")
    d = np.load(report.ROOT / "models/nebulae/shell_density.npy")
    c = np.arange(d.shape[0]) - (d.shape[0] - 1) / 2
    r = np.linalg.norm(np.stack(np.meshgrid(c, c, c, indexing="ij"), -1), axis=-1)
    print("mean density by radius (voxels) / max:",
          ", ".join(f"{k}: {d[(r > k - 1) & (r <= k)].mean() / d.max():.1e}"
                    for k in (2, 4, 8, 12, 16)))
    f = (cam.width / 2, cam.height / 2)
    rr, cc = near_focus(f, cam.height, cam.width)
    nref = np.linalg.norm(ref)
    print("| nodes | rays | midpoint grid | graded toward the star |")
    print("| --- | --- | --- | --- |")
    for steps in (128, 512):
        integ = SingleScattering(steps, light_cache=96, shadow=RayMarching(192))
        prep = integ.prepare(scene)
        for n in (16, 32, 64):
            out = []
            for focus in (None, jnp.asarray(f, float)):
                px = np.asarray(_focus_pixels(scene, cam, integ, prep, jnp.asarray(rr),
                                              jnp.asarray(cc), jax.random.key(0), n * n, focus))
                out.append(np.linalg.norm(px - ref[rr, cc]) / nref)
            print(f"| {steps} | {n} x {n} | {out[0]:.2e} | {out[1]:.2e} |", flush=True)


if __name__ == "__main__":
    main()
