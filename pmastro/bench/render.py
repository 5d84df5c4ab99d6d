"""``pmastro bench render``: speed against error of the integrators on the nebula-shell scene
(shared/reference/mitsuba), beside Mitsuba 3's own table for the same scene and machine kind.

Errors: relative L2 over the 128x128 image. Deterministic single scattering is compared with
our converged deterministic image (512 nodes per ray, 4x4 sub-pixel rays, 128^3 shadow cache),
which itself agrees with Mitsuba's reference within that reference's noise (printed). Monte
Carlo rows report their noise (an unbiased estimator's error) from the scatter of independent
passes, the same quantity as Mitsuba's "ref noise removed" column. CPU seconds are process CPU
time (both cores), the column Mitsuba's README recommends for comparing speed.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import jax
import numpy as np

from .. import media, phase
from ..camera import Perspective
from ..integrators import PathTracer, SingleScattering, SingleScatteringMC
from ..lights import PointLight
from ..render import render
from ..scene import Scene
from ._util import machine_description, markdown_table

ROOT = Path(__file__).resolve().parents[2]
SHARED = ROOT.parent / "shared" / "reference" / "mitsuba"


def _scene(n):
    dens = np.load(ROOT / "models/nebulae/shell_density.npy")
    m = media.Grid(dens, [[-1.0] * 3, [1.0] * 3], sigma_t=8.0, albedo=0.8,
                   phase=phase.HenyeyGreenstein(0.6))
    return Scene(m, PointLight([0.0, 0.0, 0.0], 10.0)), Perspective(
        [0, 0, 4.0], [0, 0, 0.0], [0, 1, 0], 30.0, n, n)


def _timed(fn):
    fn()  # warm-up: compile
    c0, w0 = time.process_time(), time.perf_counter()
    out = fn()
    return out, time.process_time() - c0, time.perf_counter() - w0


def rel_l2(a, b):
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


def bench(quick: bool):
    n = 64 if quick else 128
    scene, cam = _scene(n)
    ref, c_ref, _ = _timed(lambda: render(scene, cam, SingleScattering(
        512, light_cache=128), spp=16)[..., 0])
    lines = []
    mits = None
    if (SHARED / "ref_shell_single.npy").exists() and n == 128:
        mref = np.load(SHARED / "ref_shell_single.npy")
        lines.append(f"Our converged reference vs Mitsuba's 7424-spp reference: rel L2 "
                     f"{rel_l2(ref, mref):.4f} (Mitsuba's own noise: 0.0121); mean ratio "
                     f"{ref.sum() / mref.sum():.4f}; it took {c_ref:.1f} CPU-s.")
        mits = json.loads((SHARED / "results.json").read_text())["configs"]
    rows = []
    pts_ss = []
    for steps, spp, cache in ([(32, 1, 32), (64, 1, 64), (64, 4, 64), (128, 4, 64)] if quick
                              else [(32, 1, 32), (64, 1, 64), (64, 4, 64), (128, 4, 64),
                                    (128, 9, 64), (256, 16, 96)]):
        integ = SingleScattering(steps, light_cache=cache)
        img, cpu, wall = _timed(lambda integ=integ, spp=spp: render(scene, cam, integ,
                                                                    spp=spp)[..., 0])
        e = rel_l2(img, ref)
        rows.append([f"SingleScattering({steps}, light_cache={cache})", spp, wall, cpu, e])
        pts_ss.append((cpu, e))
    pts_mc = {}
    for label, integ, spps in [("SingleScatteringMC", SingleScatteringMC(), [1, 4, 16]),
                               ("PathTracer(64) multiple", PathTracer(64), [1, 4] if quick
                                else [1, 4, 16])]:
        for spp in spps:
            passes = 4
            imgs, cpu, wall = _timed(lambda integ=integ, spp=spp, passes=passes: np.stack([
                render(scene, cam, integ, spp=spp, key=jax.random.key(100 + p))[..., 0]
                for p in range(passes)]))
            mean = imgs.mean(0)
            noise = float(np.sqrt(np.sum(imgs.var(0, ddof=1))) / np.linalg.norm(mean))
            # error of ONE render at this spp = noise of one pass
            rows.append([label, spp, wall / passes, cpu / passes, noise])
            pts_mc.setdefault(label, []).append((cpu / passes, noise))
    table = markdown_table(["integrator", "spp", "wall s", "CPU s", "rel L2"], rows)
    mtab = ""
    mpts = {}
    if mits is not None:
        mrows = []
        for key in ("shell_single", "shell_multi"):
            for r in mits[key]["table"]:
                mrows.append([f"Mitsuba 3 volpath {key}", r["spp"], r["median_s"],
                              r["median_cpu_s"], r.get("rel_l2_ref_noise_removed", r["rel_l2"])])
                mpts.setdefault(key, []).append((r["median_cpu_s"],
                                                 r.get("rel_l2_ref_noise_removed", r["rel_l2"])))
        mtab = markdown_table(["renderer", "spp", "wall s (median)", "CPU s (median)",
                               "rel L2 (ref noise removed)"], mrows)
    return lines, table, mtab, pts_ss, pts_mc, mpts


def plot(path, pts_ss, pts_mc, mpts):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4.5))
    x, y = zip(*pts_ss, strict=True)
    ax.loglog(x, y, "o-", label="pmastro SingleScattering (deterministic)")
    for k, v in pts_mc.items():
        x, y = zip(*v, strict=True)
        ax.loglog(x, y, "s--", label=f"pmastro {k}")
    for k, v in mpts.items():
        x, y = zip(*v, strict=True)
        ax.loglog(x, y, "^:", label=f"Mitsuba 3 {k}")
    ax.set_xlabel("CPU seconds (2 cores)")
    ax.set_ylabel("relative L2 error")
    ax.set_title("nebula-shell, 128x128")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    from ..io import atomic_path

    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")


def physics_cost():
    """A scene pays only for its physics: the same cube rendered as (a) an emitter without
    scattering (no shadow rays), (b) a homogeneous scatterer (closed-form optical depths),
    (c) the identical medium given as a 64^3 grid of ones (quadrature + shadow marches)."""
    from ..integrators import EmissionAbsorption

    box = [[-1.0] * 3, [1.0] * 3]
    cam = Perspective([0, 0, 4.0], [0, 0, 0.0], [0, 1, 0], 30.0, 128, 128)
    light = PointLight([0.0, 0.0, 0.0], 10.0)
    cases = [
        ("emitter, no scattering", Scene(media.Homogeneous(2.0, emission=1.0, bounds=box),
                                         light), SingleScattering(128)),
        ("emitter, EmissionAbsorption", Scene(media.Homogeneous(2.0, emission=1.0, bounds=box)),
         EmissionAbsorption(128)),
        ("homogeneous scatterer (closed forms)",
         Scene(media.Homogeneous(2.0, 0.8, phase.Isotropic(), bounds=box), light),
         SingleScattering(128)),
        ("same medium as a 64^3 grid, shadow cache",
         Scene(media.Grid(np.ones((64, 64, 64)), box, sigma_t=2.0, albedo=0.8,
                          phase=phase.Isotropic()), light), SingleScattering(128)),
        ("same medium as a 64^3 grid, 64-step shadow marches",
         Scene(media.Grid(np.ones((64, 64, 64)), box, sigma_t=2.0, albedo=0.8,
                          phase=phase.Isotropic()), light),
         SingleScattering(128, light_cache=None)),
    ]
    rows = []
    for label, scene, integ in cases:
        _, cpu, wall = _timed(lambda scene=scene, integ=integ: render(scene, cam, integ, spp=4))
        rows.append([label, wall, cpu])
    return markdown_table(["128x128, 4 spp, 128 nodes per ray", "wall s", "CPU s"], rows)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="pmastro bench render", description=__doc__)
    p.add_argument("--cost-only", action="store_true",
                   help="only the 'a scene pays only for its physics' table")
    p.add_argument("--quick", action="store_true")
    p.add_argument("--out", help="write the tables to this Markdown file (plot beside it)")
    a = p.parse_args(argv)
    if a.cost_only:
        text = (f"### A scene pays only for its physics\n\nMachine: {machine_description()}\n"
                f"Command: `pmastro bench render --cost-only`\n\n{physics_cost()}\n")
        print(text)
        if a.out:  # appended to the main results file, atomically
            from ..io import atomic_write

            old = Path(a.out).read_text() if Path(a.out).exists() else ""
            with atomic_write(a.out, "w") as f:
                f.write(old + "\n" + text)
        return 0
    lines, table, mtab, pss, pmc, mpts = bench(a.quick)
    text = (f"## Rendering: nebula-shell, speed against error\n\nMachine: {machine_description()}"
            f"\nCommand: `pmastro bench render{' --quick' if a.quick else ''}`\n\n"
            + "\n".join(lines) + "\n\n" + table + "\n\n" + (mtab + "\n" if mtab else ""))
    print(text)
    if a.out:
        from ..io import atomic_write

        os.makedirs(os.path.dirname(os.path.abspath(a.out)), exist_ok=True)
        with atomic_write(a.out, "w") as f:
            f.write(text + "\n![error vs time](render_shell.png)\n")
        plot(Path(a.out).with_name("render_shell.png"), pss, pmc, mpts)
    return 0


if __name__ == "__main__":
    sys.exit(main())
