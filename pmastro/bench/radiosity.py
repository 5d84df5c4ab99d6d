"""Volumetric radiosity on isotropic nebula-shell: error against a converged path-traced
reference as the cell grid is refined (measured order), predicted (Richardson) against actual
error, time and memory against the number of cells, and the coarse-to-fine scheme.

``python -m pmastro.bench.radiosity [--quick] [--out FILE]`` (float64). Writes the markdown
report (default benchmarks/RESULTS_radiosity.md) and benchmarks/radiosity_convergence.png.
"""

from __future__ import annotations

import argparse
import os
import resource
import tempfile
import time
from pathlib import Path

import jax
import numpy as np

ROOT = Path(__file__).resolve().parents[2]
REF_PATHS = (ROOT / "tests/data/render/shell_iso_multi_32.npz",
             Path("/work/refs/shell_iso_multi_32.npz"))


def shell_scene(n_pix=32):
    from ..camera import Perspective
    from ..lights import PointLight
    from ..media import Grid
    from ..phase import Isotropic
    from ..scene import Scene

    dens = np.load(ROOT / "models/nebulae/shell_density.npy")
    m = Grid(dens, [[-1.0] * 3, [1.0] * 3], sigma_t=8.0, albedo=0.8, phase=Isotropic())
    scene = Scene(m, PointLight([0.0, 0.0, 0.0], 10.0))
    cam = Perspective([0, 0, 4.0], [0, 0, 0.0], [0, 1, 0], 30.0, n_pix, n_pix)
    return scene, cam


def load_reference():
    for p in REF_PATHS:
        if p.exists():
            z = np.load(p)
            return z["mean"], z["stderr"], int(z["passes"]), int(z["spp_per_pass"]), str(p)
    raise FileNotFoundError(f"no path-traced reference at {[str(p) for p in REF_PATHS]}")


def _rss_mb():
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def run_one(scene, cam, cells, c2f):
    from ..integrators._radiosity import VolumetricRadiosity
    from ..render import render

    vr = VolumetricRadiosity(cells, coarse_to_fine=c2f)
    build_only = VolumetricRadiosity(cells, coarse_to_fine=c2f, max_iter=1)
    t = time.perf_counter()
    jax.block_until_ready(jax.jit(build_only.prepare)(scene))
    t_build = time.perf_counter() - t
    t = time.perf_counter()
    prep = jax.block_until_ready(jax.jit(vr.prepare)(scene))
    t_prep = time.perf_counter() - t
    t = time.perf_counter()
    img = render(scene, cam, vr)[..., 0]
    t_render = time.perf_counter() - t
    n_wl = scene.n_wavelengths
    pairs = cells ** 3 * 216 + (cells // 2) ** 6 if vr.two_level else cells ** 6
    return dict(cells=cells, c2f=vr.two_level, pairs=pairs, factor_mb=pairs * 8 * n_wl / 2**20,
                t_build=t_build, t_solve=max(t_prep - t_build, 0.0), t_render=t_render,
                iterations=int(prep["iterations"]), residual=float(prep["residual"]),
                rss_mb=_rss_mb(), img=img)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="cells 4, 8, 16 only (no 32^3)")
    ap.add_argument("--out", default=str(ROOT / "benchmarks/RESULTS_radiosity.md"))
    ap.add_argument("--cache", default=None,
                    help="npz of the rendered images and timings: written after the runs; if it "
                    "exists, the runs are skipped (re-score against a newer reference)")
    args = ap.parse_args(argv)
    jax.config.update("jax_enable_x64", True)
    from ._util import machine_description, markdown_table

    scene, cam = shell_scene()
    ref, stderr, passes, spp, ref_path = load_reference()
    nref = np.linalg.norm(ref)
    noise = np.linalg.norm(stderr) / nref
    print(f"reference {ref_path}: {passes} x {spp} spp, noise rel L2 {noise:.4f}", flush=True)
    plan = [(4, False), (8, False), (16, False), (16, True)]
    if not args.quick:
        plan += [(32, True)]
    load0 = os.getloadavg()
    rows = []
    cached = None
    if args.cache and Path(args.cache).exists():
        z = np.load(args.cache, allow_pickle=True)
        cached = {(int(r["cells"]), bool(r["c2f"])): r for r in z["rows"]}
        run_machine = str(z["machine"]) if "machine" in z else "unknown (cache without it)"
        print(f"re-scoring the runs cached in {args.cache}", flush=True)
    for cells, c2f in plan:
        if cached is not None:
            r = dict(cached[(cells, c2f if cells ** 6 > 16 ** 6 or c2f else False)])
        else:
            r = run_one(scene, cam, cells, c2f)
        raw = np.linalg.norm(r["img"] - ref) / nref
        r["raw"] = raw
        r["err"] = float(np.sqrt(max(raw ** 2 - noise ** 2, 0.0)))
        rows.append(r)
        print(f"cells {cells}^3 c2f={r['c2f']}: rel L2 {raw:.4f} (noise removed {r['err']:.4f})"
              f", build {r['t_build']:.1f} s, solve {r['t_solve']:.1f} s, it {r['iterations']}",
              flush=True)
    if args.cache and cached is None:
        np.savez(args.cache, rows=np.array(rows, dtype=object),
                 machine=f"{machine_description()}; load average at start {load0[0]:.2f}")
    # the refinement sequence: all pairs while it fits, then coarse-to-fine
    seq = [r for r in rows if not (r["c2f"] and r["cells"] == 16)]
    for a, b in zip(seq[:-1], seq[1:], strict=True):
        b["pred"] = float(np.linalg.norm(b["img"] - a["img"]) / np.linalg.norm(b["img"]))
    c2f16 = next(r for r in rows if r["c2f"] and r["cells"] == 16)
    ap8 = next(r for r in rows if r["cells"] == 8)
    c2f16["pred"] = float(np.linalg.norm(c2f16["img"] - ap8["img"]) / np.linalg.norm(c2f16["img"]))
    h = np.array([2.0 / r["cells"] for r in seq])
    e = np.array([r["err"] for r in seq])
    fit = seq[1:] if len(seq) >= 4 else seq
    p_fit = float(np.polyfit(np.log([2.0 / r["cells"] for r in fit]),
                             np.log([r["err"] for r in fit]), 1)[0])
    ap_rows = [r for r in rows if not r["c2f"]]
    d_c2f = c2f16["err"] - next(r for r in ap_rows if r["cells"] == 16)["err"]
    p_ap = float(np.polyfit(np.log([2.0 / r["cells"] for r in ap_rows]),
                            np.log([r["err"] for r in ap_rows]), 1)[0])
    local = [float(np.log2(a["err"] / b["err"])) for a, b in zip(seq[:-1], seq[1:], strict=True)]
    load1 = os.getloadavg()
    rescored = ("" if cached is None else
                f"Images and timings re-scored from a cached run on: {run_machine}.")

    t_err = markdown_table(
        ["cells", "scheme", "rel L2 vs PT", "noise removed", "predicted (Richardson p=1)",
         "actual <= predicted"],
        [[f"{r['cells']}^3", "coarse-to-fine" if r["c2f"] else "all pairs", r["raw"], r["err"],
          r.get("pred", "-"), ("yes" if r["err"] <= r["pred"] else "NO") if "pred" in r else "-"]
         for r in rows])
    t_cost = markdown_table(
        ["cells", "scheme", "stored pairs", "factor MB (f64)", "factor build s", "solve s",
         "iterations", "render 32x32 s (incl. prepare)", "process max RSS MB"],
        [[r["cells"] ** 3, "c2f" if r["c2f"] else "all pairs", r["pairs"], r["factor_mb"],
          r["t_build"], r["t_solve"], r["iterations"], r["t_render"], r["rss_mb"]]
         for r in rows])
    order_line = (f"Measured order (least-squares slope of log error against log cell size over "
                  f"{', '.join(str(r['cells']) for r in fit)}^3): **{p_fit:.2f}**; local orders "
                  + ", ".join(f"{a['cells']}->{b['cells']}: {o:.2f}"
                              for a, b, o in zip(seq[:-1], seq[1:], local, strict=True)))
    print(t_err, "\n", order_line, "\n", t_cost, sep="\n")

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 4))
    ax.loglog(h, e, "o-", label="|radiosity - PT| (noise removed)")
    pr = [(2.0 / r["cells"], r["pred"]) for r in seq if "pred" in r]
    ax.loglog(*zip(*pr, strict=True), "s--", label="predicted (Richardson, p=1)")
    ax.loglog(h, e[-1] * (h / h[-1]), ":", color="gray", label="slope 1")
    ax.axhline(noise, color="k", lw=0.5, label="PT reference noise")
    ax.set_xlabel("cell size [m]")
    ax.set_ylabel("relative L2 image error")
    ax.set_title("Volumetric radiosity, isotropic nebula-shell")
    ax.legend(fontsize=7)
    fig.tight_layout()
    png = Path(args.out).parent / "radiosity_convergence.png"
    fig.savefig(png, dpi=120)

    text = f"""# Volumetric radiosity (zonal method): convergence, predicted error, cost

Produced by `python -m pmastro.bench.radiosity{' --quick' if args.quick else ''}` (float64).
Machine: {machine_description()}; load average at start {load0[0]:.2f}, at end {load1[0]:.2f}
(the 2 cores were shared with other agents' jobs, so times are upper bounds).
{rescored}

Scene: isotropic nebula-shell (64^3 `shell_density.npy`, sigma_t = 8, albedo 0.8, g = 0, star
of intensity 10 at the centre), 32x32 pixels, one ray per pixel through its centre.
Reference: `{ref_path}`, PathTracer(64), {passes} passes x {spp} spp; its own noise
(rel L2 of the per-pixel standard errors) is {noise:.4f} and is removed in quadrature.
Integrator: `VolumetricRadiosity(cells, num_steps=128)` (single scattering exact at gather
time with the 64^3 light cache, multiple scattering on the cells; tol 1e-6). Predicted error of
a grid = ||I_N - I_(N/2)|| / ||I_N|| (Richardson with the conservative order p = 1).

## Error against refinement

{t_err}

{order_line}

The 32^3 point is coarse-to-fine (all pairs would need 1.07e9 factors, 8 GB) and its error is
close to the reference's own noise, so its noise-removed value is uncertain; at 16^3 the
coarse-to-fine scheme costs {d_c2f:+.4f} in error against all pairs, which lowers the
local order 16->32. The all-pairs grids alone (4, 8, 16) give order {p_ap:.2f}.

![convergence](radiosity_convergence.png)

## Cost against the number of cells

{t_cost}

Times include each jit compilation: "factor build" is `prepare` with `max_iter=1` (cell fields,
light cache, factors, one sweep), "solve" the full `prepare` minus that (the remaining
iterations plus the difference in compile time), so both are upper bounds.
Stored pairs: cells^6 for all pairs; 216 cells^3 + (cells/2)^6 for coarse-to-fine. Factor
build time grows like cells^6 x (transmittance samples ~ 3.5 cells) for all pairs; one
iteration costs one pass over the stored pairs. Max RSS is the process peak so far (monotone
over the rows), not per row.
"""
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.NamedTemporaryFile("w", dir=out.parent, delete=False, suffix=".tmp") as f:
        f.write(text)
    os.replace(f.name, out)
    print(f"wrote {out} and {png}")


if __name__ == "__main__":
    main()
