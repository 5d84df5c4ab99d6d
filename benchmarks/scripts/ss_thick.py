"""Single scattering in optically thick media: the camera-ray step rule and the light cache.

    taskset -c 0 python benchmarks/scripts/ss_thick.py [slab] [shell] [cloud] [speed] [speed64]

Three tables (float64; all by default), and ``speed``: one line of render seconds, float32 as
the CLI (the report's 32 x 32 nebula-shell, 128 nodes, 64^3 light cache, 4 rays per pixel; and
models/atmospheres/orbit.toml as specified; the report's homog-single at 64 nodes, equiangular,
64 rays per pixel), the best of two calls after the first; ``speed64`` the same in float64 (as
the report):
- ``slab``: a homogeneous slab (2 thick, 2e3 wide) under a directional light, viewed at the
  zenith, against its closed form, as a ``Homogeneous`` medium (closed-form optical depths)
  and as a uniform ``Grid`` (camera optical depth by quadrature, shadows from the default
  64^3 light cache), for vertical optical depths 1 ... 1e3 and 16 / 64 / 256 camera nodes.
- ``shell``: the report's nebula-shell scene (32 x 32, HG 0.6) against the report's reference
  (benchmarks/refs/shell_single_32_v2.npz: 1536 nodes, 224^3 light cache, 20 x 20 rays per
  pixel), at the settings of the report's rows and auto's coarse light caches.
- ``cloud``: a dense cube (16^3 of a 32^3 grid, density 1, elsewhere 1e-6) lit from the side,
  sigma_t 1 / 10 / 100, against 8192 camera nodes with 1024-step shadow marches, with and
  without the light cache: sharp faces, where no interpolation is exact.
Uses the public API only, so it runs unchanged on earlier commits (the before/after tables
of benchmarks/RESULTS_render.md ran it in a worktree of the previous commit).
"""

from __future__ import annotations

import pathlib
import sys

import jax
import numpy as np

jax.config.update("jax_enable_x64", True)

from pmastro import media, phase  # noqa: E402
from pmastro.camera import Orthographic  # noqa: E402
from pmastro.integrators import SingleScattering  # noqa: E402
from pmastro.lights import DirectionalLight  # noqa: E402
from pmastro.render import render  # noqa: E402
from pmastro.scene import Scene  # noqa: E402
from pmastro.transmittance import RayMarching  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parents[2]
SLAB = [[-1e3, -1e3, -1.0], [1e3, 1e3, 1.0]]
TAUS = (1.0, 10.0, 30.0, 100.0, 1e3)


def slab():
    cam = Orthographic([0, 0, 3.0], [0, 0, 0.0], (0, 1, 0), 0.02, 1, 1)
    print("| medium | mu0 | nodes | " + " | ".join(f"tau {t:g}" for t in TAUS) + " |")
    print("| --- | --- | --- |" + " --- |" * len(TAUS))
    for kind in ("Homogeneous", "Grid (64^3 cache)"):
        for mu0 in (1.0, 0.5):
            a = 1.0 + 1.0 / mu0
            for n in (16, 64, 256):
                errs = []
                for tau in TAUS:
                    sig = tau / 2.0
                    ph = phase.Isotropic()
                    m = (media.Homogeneous(sig, 1.0, ph, bounds=SLAB) if kind == "Homogeneous"
                         else media.Grid(np.ones((4, 4, 4)), SLAB, sigma_t=sig, albedo=1.0,
                                         phase=ph))
                    sc = Scene(m, DirectionalLight([np.sqrt(1 - mu0 * mu0), 0.0, mu0], 1.0))
                    v = float(render(sc, cam, SingleScattering(n), spp=1)[0, 0, 0])
                    ref = -np.expm1(-tau * a) / (4 * np.pi * a)
                    errs.append(v / ref - 1.0)
                print(f"| {kind} | {mu0} | {n} | " + " | ".join(f"{e:+.1e}" for e in errs)
                      + " |", flush=True)


def shell():
    from pmastro.bench import report

    ref = np.load(ROOT / "benchmarks/refs/shell_single_32_v2.npz")["mean"]
    cam = report.mitsuba_camera()
    sc = report.shell_scene(0.6)
    print("| nodes | light cache | rays per pixel | rel L2 vs reference |")
    print("| --- | --- | --- | --- |")
    for n, lc, spp in ((16, 64, 1), (32, 64, 4), (64, 64, 16), (128, 64, 16), (128, 16, 16),
                       (128, 24, 16), (128, 32, 16), (128, 128, 16), (256, 96, 16)):
        img = render(sc, cam, SingleScattering(n, light_cache=lc), spp=spp)
        print(f"| {n} | {lc}^3 | {spp} | "
              f"{np.linalg.norm(img - ref) / np.linalg.norm(ref):.3e} |", flush=True)


def cloud():
    d = np.full((32, 32, 32), 1e-6)
    d[8:24, 8:24, 8:24] = 1.0
    cam = Orthographic([3.0, 0.5, 0.5], [0.0, 0.0, 0.0], (0, 0, 1), 1.0, 6, 6)
    rows = ((256, None), (64, None), (16, None), (256, 32), (256, 64), (256, 128))
    print("| sigma_t | " + " | ".join(f"{n} nodes, cache {lc}" for n, lc in rows) + " |")
    print("| --- |" + " --- |" * len(rows))
    for sig in (1.0, 10.0, 100.0):
        m = media.Grid(d, [[-1.0] * 3, [1.0] * 3], sigma_t=sig, albedo=0.9,
                       phase=phase.HenyeyGreenstein(0.3))
        sc = Scene(m, DirectionalLight([1.0, 0.0, 0.2], 1.0))
        ref = render(sc, cam, SingleScattering(8192, light_cache=None,
                                               shadow=RayMarching(1024)), spp=1, pixel_batch=2)
        errs = []
        for n, lc in rows:
            img = render(sc, cam, SingleScattering(n, light_cache=lc), spp=1)
            errs.append(np.linalg.norm(img - ref) / np.linalg.norm(ref))
        print(f"| {sig:g} | " + " | ".join(f"{e:.2e}" for e in errs) + " |", flush=True)


def speed(x64=False):
    import time

    from pmastro.bench import report
    from pmastro.spec import load

    jax.config.update("jax_enable_x64", x64)
    cam = report.mitsuba_camera()
    sc = report.shell_scene(0.6)
    hs = report.homog_scene()
    job = load(ROOT / "models/atmospheres/orbit.toml")
    out = []
    for name, f in (("shell", lambda: render(sc, cam, SingleScattering(128, light_cache=64),
                                             spp=4)),
                    ("orbit", lambda: render(job.scene, job.camera, job.integrator,
                                             spp=job.spp)),
                    ("homog", lambda: render(hs, cam, SingleScattering(
                        64, sampling="equiangular"), spp=64))):
        f()
        ts = []
        for _ in range(2):
            t0 = time.perf_counter()
            f()
            ts.append(time.perf_counter() - t0)
        out.append(f"{name} {min(ts):.3f} s")
    print("speed:", ", ".join(out), flush=True)


def main(argv):
    parts = argv or ["slab", "shell", "cloud"]
    for p in parts:
        {"slab": slab, "shell": shell, "cloud": cloud, "speed": speed,
         "speed64": lambda: speed(True)}[p]()
        print()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
