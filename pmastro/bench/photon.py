"""``python -m pmastro.bench.photon [--quick] [--out FILE]``: volumetric photon mapping on the
isotropic nebula-shell scene against the converged path-traced reference (all orders).

Tables: bias against radius / k and photon count (two photon seeds per setting: the error of
their mean, the seed-to-seed noise, and the bias = sqrt(err^2 - noise^2) with the reference's
own noise removed in quadrature), an error-against-time curve of both estimators and of the
path tracer, and the beam-vs-kNN comparison at equal time (log-log interpolation of the
curves). Times are wall seconds of a full ``render`` call after a first (compiling) call, i.e.
photon tracing + grid build + single-scattering cache + gather.
Writes ``benchmarks/RESULTS_photon.md`` and ``benchmarks/photon_error_time.png``.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import jax
import numpy as np

from .. import media, phase
from ..camera import Perspective
from ..integrators import PathTracer
from ..integrators._photon import PhotonMapBeam, PhotonMapKNN
from ..lights import PointLight
from ..render import render
from ..scene import Scene
from ._util import machine_description, markdown_table

ROOT = Path(__file__).resolve().parents[2]


def _reference():
    for p in (ROOT / "tests/data/render/shell_iso_multi_32.npz",
              ROOT.parent / "refs/shell_iso_multi_32.npz"):
        if p.exists():
            z = np.load(p)
            return p, z["mean"], z["stderr"], int(z["passes"]) * int(z["spp_per_pass"])
    raise FileNotFoundError("shell_iso_multi_32.npz (the path-traced reference) not found in "
                            "tests/data/render/ or ../refs/.")


def _scene():
    dens = np.load(ROOT / "models/nebulae/shell_density.npy")
    m = media.Grid(dens, [[-1.0] * 3, [1.0] * 3], sigma_t=8.0, albedo=0.8,
                   phase=phase.Isotropic())
    return Scene(m, PointLight([0.0, 0.0, 0.0], 10.0)), Perspective(
        [0, 0, 4.0], [0, 0, 0.0], [0, 1, 0], 30.0, 32, 32)


def _timed_render(scene, cam, integ, **kw):
    render(scene, cam, integ, **kw)  # compile
    t0 = time.perf_counter()
    img = render(scene, cam, integ, **kw)[..., 0]
    return img, time.perf_counter() - t0


def _knn(n, k, seed=0):
    # search radius ~ 1.5x the k-th neighbour distance in the dense shell (measured scale)
    return PhotonMapKNN(n, k, max_radius=1.5 * (k / n) ** (1 / 3), seed=seed)


def _beam(n, r, seed=0):
    return PhotonMapBeam(n, r, seed=seed)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer settings (a few minutes)")
    ap.add_argument("--out", default=str(ROOT / "benchmarks/RESULTS_photon.md"))
    args = ap.parse_args(argv)
    out = Path(args.out)
    scene, cam = _scene()
    ref_path, ref, stderr, ref_spp = _reference()
    nref = np.linalg.norm(ref)
    ref_noise = float(np.linalg.norm(stderr) / nref)

    def err(img):
        e = float(np.linalg.norm(img - ref) / nref)
        return e, float(np.sqrt(max(e * e - ref_noise**2, 0.0)))

    lines = ["# Volumetric photon mapping on the isotropic nebula shell (32x32)", "",
             f"Machine: {machine_description()}; `nproc` = {os.cpu_count()}; other agents' "
             "jobs were running on the same 2 cores (timings are indicative).", "",
             f"Reference: {ref_path.name}, PathTracer(64), {ref_spp} spp/pixel; its own noise "
             f"rel L2 = {ref_noise:.4f} (removed in quadrature in the 'err' columns).",
             "Both photon maps: direct='exact' (single scattering by quadrature, "
             "SingleScattering(128, light_cache=64)), photons stored from the 2nd event on.",
             ""]
    print("\n".join(lines))

    # -- bias against radius / k ---------------------------------------------------------
    if args.quick:
        ns = [16384, 65536]
        radii = [0.08, 0.04]
        ks = [16, 64]
    else:
        ns = [16384, 65536, 262144]
        radii = [0.08, 0.04, 0.02]
        ks = [8, 32, 128]
    rows = []
    for est, params, make in (("beam", radii, _beam), ("knn", ks, _knn)):
        for n in ns:
            for q in params:
                imgs, times = [], []
                for seed in (0, 1):
                    img, dt = _timed_render(scene, cam, make(n, q, seed))
                    imgs.append(img)
                    times.append(dt)
                mean = 0.5 * (imgs[0] + imgs[1])
                e1 = err(imgs[0])[1]
                # seed-to-seed noise of one map, and of the 2-map mean
                noise1 = float(np.linalg.norm(imgs[0] - imgs[1]) / nref / np.sqrt(2))
                em = err(mean)[1]
                bias = float(np.sqrt(max(em**2 - noise1**2 / 2, 0.0)))
                sgn = float((mean.sum() - ref.sum()) / ref.sum())
                rows.append([est, n, q, round(min(times), 2), e1, noise1, bias, sgn])
                print(rows[-1], flush=True)
    t1 = markdown_table(["estimator", "n_photons", "radius / k", "s per render",
                         "rel L2 err (1 seed)", "seed noise", "bias (est.)",
                         "image-sum bias"], rows)
    lines += ["## Bias against radius (beam) and k (kNN)", "",
              "err: rel L2 of one map (seed 0) vs the reference, reference noise removed; "
              "seed noise: rel L2 of (seed0 - seed1)/sqrt(2); bias: sqrt(err(mean of 2)^2 - "
              "noise^2/2); image-sum bias: relative error of the image sum (mean of 2 seeds).",
              "", t1, ""]

    # -- error against time ----------------------------------------------------------------
    if args.quick:
        beam_curve = [(8192, 0.08), (32768, 0.05), (131072, 0.035)]
        knn_curve = [(8192, 16), (32768, 32), (131072, 48)]
        pt_spp = [4, 16]
    else:
        beam_curve = [(8192, 0.08), (32768, 0.05), (131072, 0.035), (524288, 0.025)]
        knn_curve = [(8192, 16), (32768, 32), (131072, 48), (524288, 64)]
        pt_spp = [4, 16, 64]
    curves = {"beam": [], "knn": [], "path tracer": []}
    crow = []
    for name, pts, make in (("beam", beam_curve, _beam), ("knn", knn_curve, _knn)):
        for n, q in pts:
            img, dt = _timed_render(scene, cam, make(n, q))
            e = err(img)[1]
            curves[name].append((dt, e))
            crow.append([name, f"n={n}, {'r' if name == 'beam' else 'k'}={q}", round(dt, 2), e])
            print(crow[-1], flush=True)
    for spp in pt_spp:
        img, dt = _timed_render(scene, cam, PathTracer(64), spp=spp, key=jax.random.key(123))
        e = err(img)[1]
        curves["path tracer"].append((dt, e))
        crow.append(["path tracer", f"spp={spp}", round(dt, 2), e])
        print(crow[-1], flush=True)
    lines += ["## Error against time", "", markdown_table(
        ["method", "setting", "wall s", "rel L2 err (ref noise removed)"], crow), ""]

    # -- equal time ------------------------------------------------------------------------
    def at_time(curve, t):
        ts, es = np.log([c[0] for c in curve]), np.log([c[1] for c in curve])
        o = np.argsort(ts)
        return float(np.exp(np.interp(np.log(t), ts[o], es[o])))

    lo = max(min(c[0] for c in curves["beam"]), min(c[0] for c in curves["knn"]))
    hi = min(max(c[0] for c in curves["beam"]), max(c[0] for c in curves["knn"]))
    eq = []
    for t in np.geomspace(lo, hi, 4) if hi > lo else [lo]:
        eb, ek = at_time(curves["beam"], t), at_time(curves["knn"], t)
        eq.append([round(float(t), 2), eb, ek, ek / eb])
    lines += ["## Beam vs k-NN at equal time", "",
              "Errors interpolated log-log along each curve at the same wall time (inside the "
              "range both curves cover); ratio > 1: the beam estimate wins.", "",
              markdown_table(["wall s", "beam err", "kNN err", "kNN / beam"], eq), ""]
    # rates: slope of log err against log time
    for name in ("beam", "knn", "path tracer"):
        c = np.array(curves[name])
        if len(c) >= 2:
            slope = np.polyfit(np.log(c[:, 0]), np.log(c[:, 1]), 1)[0]
            lines.append(f"- {name}: err ~ time^{slope:.2f} over this range")
    lines.append("")

    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(5.5, 4))
        for name, mk in (("beam", "o-"), ("knn", "s-"), ("path tracer", "^--")):
            c = np.array(curves[name])
            ax.loglog(c[:, 0], c[:, 1], mk, label=name)
        ax.set_xlabel("wall time per render [s]")
        ax.set_ylabel("rel L2 error vs PT reference")
        ax.set_title("nebula shell (isotropic), 32x32")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend()
        png = out.parent / "photon_error_time.png"
        fig.tight_layout()
        tmp = png.with_suffix(".tmp.png")
        fig.savefig(tmp, dpi=110)
        os.replace(tmp, png)
        lines.append(f"Plot: {png.name}")
    except ImportError:
        lines.append("(matplotlib missing: no plot)")
    text = "\n".join(lines) + "\n"
    print(text)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(".tmp")
    tmp.write_text(text)
    os.replace(tmp, out)


if __name__ == "__main__":
    main()
