"""Issue 3: where the nebula-shell z-score over *all* ref > 0 pixels comes from.

Run from the repository root with ../shared beside it:
    python benchmarks/scripts/mitsuba_outliers.py

Prints (1) the rms z of our single-scattering image against Mitsuba's 7424-spp reference over
every ref > 0 pixel, over the pixels the reference's own numpy check used (every 4th row and
column, se > 0: results.json shell_single_numpy_check, rms z 1.22 there) and without the
one-event pixels; (2) for every pixel with |z| > 10: Mitsuba's value and stderr, ours, and the
value of the reference's *own* independent numpy ray marcher (run_mitsuba.shell_single_numpy,
imported from ../shared/reference/mitsuba, evaluated at that pixel with 4x4 sub-pixel rays).
"""

import importlib.util
import pathlib
import sys

import numpy as np

from pmastro import media, phase
from pmastro.camera import Perspective
from pmastro.integrators import SingleScattering
from pmastro.lights import PointLight
from pmastro.render import render
from pmastro.scene import Scene

ROOT = pathlib.Path(__file__).resolve().parents[2]
MITS = ROOT.parent / "shared" / "reference" / "mitsuba"


def main():
    spec = importlib.util.spec_from_file_location("run_mitsuba", MITS / "run_mitsuba.py")
    rm = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(rm)
    ref = np.load(MITS / "ref_shell_single.npy").astype(float)
    se = np.load(MITS / "ref_shell_single_stderr.npy").astype(float)
    dens = np.load(MITS / "density.npy")
    m = media.Grid(dens, [[-1.0] * 3, [1.0] * 3], sigma_t=8.0, albedo=0.8,
                   phase=phase.HenyeyGreenstein(0.6))
    cam = Perspective([0, 0, 4.0], [0, 0, 0.0], [0, 1, 0], 30.0, 128, 128)
    img = np.asarray(render(Scene(m, PointLight([0, 0, 0.0], 10.0)), cam,
                            SingleScattering(128, light_cache=64), spp=4)[..., 0], float)
    pos = ref > 0
    z = np.where(pos, (img - ref) / np.where(pos, se, 1.0), 0.0)
    rms = lambda mask: float(np.sqrt(np.mean(z[mask] ** 2)))
    sub = np.zeros_like(pos)
    sub[::4, ::4] = True
    one = pos & (se >= 0.999 * ref)  # exactly one of the 29 passes was non-zero
    print(f"rel L2 {np.linalg.norm(img - ref) / np.linalg.norm(ref):.4f}")
    print(f"rms z, all {pos.sum()} ref > 0 pixels: {rms(pos):.2f}")
    print(f"rms z, the reference's own check pixels (every 4th row/col, se > 0; "
          f"{(pos & sub).sum()}): {rms(pos & sub):.2f}")
    print(f"rms z, without the {one.sum()} pixels where se == ref (one non-zero pass): "
          f"{rms(pos & ~one):.2f}")
    print(f"rms z, se < 0.5 ref ({(pos & (se < 0.5 * ref)).sum()} pixels): "
          f"{rms(pos & (se < 0.5 * ref)):.2f}")
    big = np.argwhere(pos & (np.abs(z) > 10))
    print(f"\n{len(big)} pixels with |z| > 10; their share of sum z^2: "
          f"{np.sum(z[tuple(big.T)] ** 2) / np.sum(z[pos] ** 2):.3f}")
    print("| pixel | Mitsuba | its stderr | se/ref | ours | reference's numpy marcher "
          "| ours/numpy |")
    print("|---|---|---|---|---|---|---|")
    orig = rm.camera_rays
    for r, c in big:
        rm.camera_rays = lambda rows, cols, sub, r=r, c=c: orig(np.array([r]), np.array([c]), 4)
        lnp, _ = rm.shell_single_numpy(dens, stride=1)
        v = float(np.asarray(lnp).ravel()[0])
        print(f"| ({r}, {c}) | {ref[r, c]:.3g} | {se[r, c]:.3g} | {se[r, c] / ref[r, c]:.2f} "
              f"| {img[r, c]:.3g} | {v:.3g} | {img[r, c] / v:.3f} |", flush=True)
    rm.camera_rays = orig
    return 0


if __name__ == "__main__":
    sys.exit(main())
