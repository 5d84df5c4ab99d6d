"""How much of the report sky's sub-pixel error sits on the fisheye's rim pixels (those the
image circle cuts), at 64 adaptive nodes and 16 Gauss-Legendre shadow nodes: for n x n
sub-pixel rays, the difference from the next count on the ladder, its share on the rim, and
the error against the report reference (all pixels, and the others only).

    python benchmarks/scripts/sky_rim_share.py
"""

import jax
import numpy as np

jax.config.update("jax_enable_x64", True)

from pmastro.bench import report  # noqa: E402
from pmastro.integrators import SingleScattering  # noqa: E402
from pmastro.render import render  # noqa: E402
from pmastro.transmittance import GaussLegendre  # noqa: E402


def main():
    job = report.sky_job()
    sc, cam = job.scene, job.camera
    cov = np.array([[float(cam.coverage(r, c)) for c in range(cam.width)]
                    for r in range(cam.height)])
    rim = (cov > 0) & (cov < 1)
    ref = report.references()["sky"][0]
    nr = np.linalg.norm(ref)
    integ = SingleScattering(64, sampling="adaptive", shadow=GaussLegendre(16))
    imgs = {s: np.asarray(render(sc, cam, integ, spp=s)) for s in (16, 36, 64, 144, 256)}
    ks = sorted(imgs)
    print("spp -> next | difference | its share on the rim | vs reference | vs ref, off rim")
    for a, b in zip(ks, ks[1:], strict=False):
        d = imgs[a] - imgs[b]
        e = imgs[a] - ref
        print(f"{a} -> {b} | {np.linalg.norm(d) / nr:.3g} | "
              f"{np.linalg.norm(d[rim]) / np.linalg.norm(d):.3f} | {np.linalg.norm(e) / nr:.3g} | "
              f"{np.linalg.norm(e[~rim]) / nr:.3g}")


if __name__ == "__main__":
    main()
