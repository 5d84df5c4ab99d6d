"""The pilot's preview, capped (``auto.PREVIEW_PER_PILOT``) against a full-image preview:
pilot seconds, the preview's share, and the choice, for report scenes at 32^2 and 128^2 pixels.

    python benchmarks/scripts/preview_cap.py [--tols 0.1,0.01] [--sizes 32,128]

The full preview is the same code with ``PREVIEW_PER_PILOT`` so large that every pixel is a
block (b = 1). Each (scene, size, tolerance, variant) runs ``--reps`` times (compilation is
excluded from pilot seconds, as in the report); the table gives the median pilot seconds and the
preview's part of them. Errors of the chosen settings are not measured here (no 128^2
references): the report measures them at 32^2.
"""

import argparse
import statistics

import jax
import numpy as np

jax.config.update("jax_enable_x64", True)

from pmastro import auto  # noqa: E402
from pmastro.bench import report  # noqa: E402


def scene_camera(name, n):
    if name == "sky":
        job = report.sky_job(n)
        return job.scene, job.camera
    scene = report.homog_scene() if name.startswith("homog") else report.shell_scene(0.6)
    return scene, report.mitsuba_camera(n)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenes", default="homog-single,shell-single,sky")
    ap.add_argument("--tols", default="0.1,0.01")
    ap.add_argument("--sizes", default="32,128")
    ap.add_argument("--reps", type=int, default=3)
    a = ap.parse_args()
    orig = auto._Pilot.pixels
    preview = []

    def pixels(self, integ, spp, rows, cols, key=None, focus_spp=None):
        r0 = self.run_s
        out = orig(self, integ, spp, rows, cols, key=key, focus_spp=focus_spp)
        if not preview[-1]:  # the first call of a choice is its preview
            preview[-1].append(self.run_s - r0)
        return out

    auto._Pilot.pixels = pixels
    cap = auto.PREVIEW_PER_PILOT
    print("| scene | pixels | tolerance | preview | preview pixels | pilot s (median) | "
          "preview s | choice |")
    print("|---|---|---|---|---|---|---|---|")
    for name in a.scenes.split(","):
        for n in (int(x) for x in a.sizes.split(",")):
            scene, cam = scene_camera(name, n)
            for tol in (float(x) for x in a.tols.split(",")):
                for label, per in (("full", 10**9), ("capped", cap)):
                    auto.PREVIEW_PER_PILOT = per
                    npix = auto._preview_pixels(n, n, per * 64, auto.focus_of(scene, cam))[0]
                    pil, pre, ch = [], [], None
                    for _ in range(a.reps):
                        preview.append([])
                        ch = auto.choose(scene, cam, tol, orders=report.ORDERS[name],
                                         max_seconds=report.MAX_AUTO_S)
                        pil.append(ch.pilot_seconds)
                        pre.append(preview[-1][0])
                    sett = ", ".join(f"{k}={v}" for k, v in ch.settings.items())
                    print(f"| {name} | {n}^2 | {tol:g} | {label} | {np.size(npix)} | "
                          f"{statistics.median(pil):.3g} | {statistics.median(pre):.3g} | "
                          f"{ch.method}: {sett} |", flush=True)
    auto.PREVIEW_PER_PILOT = cap


if __name__ == "__main__":
    main()
