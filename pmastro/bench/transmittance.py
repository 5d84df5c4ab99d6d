"""``pmastro bench transmittance``: time and error of every transmittance estimator.

Scenes: a homogeneous slab (tau = 1), the nebula-shell grid (shared/reference/mitsuba density,
sigma_t = 8 density in [-1, 1]^3, rays from (0, 0, 4) through pixel centres of the 30-degree
camera), slant paths through an exponential Rayleigh atmosphere (550 nm) and a particle nebula.
Errors are RMSE over rays of T against the exact (closed-form) transmittance or, where there is
none, a converged deterministic reference (named in the table).
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from .. import media, optics
from ..transmittance import (
    DeltaTracking,
    Exact,
    GaussLegendre,
    RatioTracking,
    RayMarching,
    ResidualRatioTracking,
)
from ._util import machine_description, markdown_table, time_call


def _shell_density_path() -> Path:
    here = Path(__file__).resolve().parents[2] / "models" / "nebulae" / "shell_density.npy"
    if here.exists():
        return here
    shared = Path(__file__).resolve().parents[3] / "shared/reference/mitsuba/density.npy"
    if shared.exists():
        return shared
    raise FileNotFoundError("nebula-shell density not found (models/nebulae/shell_density.npy)")


def scenes(quick: bool):
    out = {}
    n_side = 12 if quick else 24
    # 1. homogeneous slab, tau = 1 along every (vertical) ray
    slab = media.Homogeneous(1.0, bounds=[[-1e3, -1e3, 0.0], [1e3, 1e3, 1.0]])
    o = jnp.tile(jnp.array([[0.0, 0.0, -1.0]]), (64, 1))
    d = jnp.tile(jnp.array([[0.0, 0.0, 1.0]]), (64, 1))
    out["slab tau=1"] = (slab, o, d, "exact")
    # 2. nebula-shell grid, camera rays through pixel centres
    dens = np.load(_shell_density_path())
    grid = media.Grid(dens, [[-1, -1, -1], [1, 1, 1]], sigma_t=8.0)
    t = np.tan(np.radians(15.0))
    u = (np.arange(n_side) + 0.5) / n_side
    uu, vv = np.meshgrid(u, u)
    dirs = np.stack([(2 * uu - 1) * t, (1 - 2 * vv) * t, -np.ones_like(uu)], -1).reshape(-1, 3)
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    o = jnp.tile(jnp.array([[0.0, 0.0, 4.0]]), (dirs.shape[0], 1))
    out["nebula-shell grid"] = (grid, o, jnp.asarray(dirs), "RayMarching(16384)")
    # 3. exponential Rayleigh atmosphere at 550 nm, from the ground at zenith angles 0-85 deg
    air = optics.Species.rayleigh_air([550.0])
    atm = media.ExponentialAtmosphere(air, 2.547e25, 8.0e3, top_altitude=1.0e5)
    th = np.radians(np.linspace(0.0, 85.0, 32))
    dirs = np.stack([np.sin(th), np.zeros_like(th), np.cos(th)], -1)
    o = jnp.tile(jnp.array([[0.0, 0.0, 6.371e6 + 1.0]]), (th.size, 1))
    out["atmosphere slant"] = (atm, o, jnp.asarray(dirs), "GaussLegendre(2048)")
    # 4. particle nebula: 256 kernels on a noisy shell, orthographic rays along -z
    rng = np.random.default_rng(0)
    v = rng.normal(size=(256, 3))
    v = v / np.linalg.norm(v, axis=1, keepdims=True) * rng.normal(0.6, 0.05, (256, 1))
    parts = media.Particles(v, rng.uniform(0.05, 0.12, 256), rng.uniform(0.5, 1.5, 256) / 40,
                            sigma_t=1.0)
    n_side = n_side // 2  # every lookup sums 256 kernels
    xy = (np.arange(n_side) + 0.5) / n_side * 1.6 - 0.8
    xx, yy = np.meshgrid(xy, xy)
    o = np.stack([xx.ravel(), yy.ravel(), np.full(xx.size, 3.0)], -1)
    d = np.tile([[0.0, 0.0, -1.0]], (o.shape[0], 1))
    out["particle nebula"] = (parts, jnp.asarray(o), jnp.asarray(d), "exact")
    return out


def reference(medium, o, d, kind):
    if kind == "exact":
        est = Exact()
    elif kind.startswith("RayMarching"):
        est = RayMarching(int(kind[12:-1]))
    else:
        est = GaussLegendre(int(kind[14:-1]))
    f = jax.jit(jax.vmap(lambda oo, dd: est(medium, oo, dd, 1e30).T[0]))
    return np.asarray(f(o, d))


def run_estimator(medium, o, d, est, spp: int, seed: int = 0):
    """Returns a jitted ``f(keys) -> (mean T per ray, per-sample var per ray, lookups/ray)``."""

    def one_ray(oo, dd, k):
        ks = jax.random.split(k, spp)
        r = jax.vmap(lambda kk: est(medium, oo, dd, 1e30, kk))(ks)
        T = r.T[:, 0]
        return T.mean(), T.var(), r.lookups.mean(dtype=T.dtype)

    f = jax.jit(jax.vmap(one_ray))
    keys = jax.random.split(jax.random.key(seed), o.shape[0])
    return f, (o, d, keys)


def estimators(quick: bool, medium):
    det = [("GaussLegendre(8)", GaussLegendre(8), 1), ("GaussLegendre(32)", GaussLegendre(32), 1),
           ("GaussLegendre(128)", GaussLegendre(128), 1),
           ("RayMarching(16)", RayMarching(16), 1), ("RayMarching(64)", RayMarching(64), 1),
           ("RayMarching(256)", RayMarching(256), 1)]
    if medium.has_exact_optical_depth:
        det = [("Exact", Exact(), 1)] + det
    spps = [4, 32] if quick else [4, 64]
    mc = []
    for s in spps:
        mc += [(f"DeltaTracking x{s}", DeltaTracking(), s),
               (f"RatioTracking x{s}", RatioTracking(), s),
               (f"ResidualRatioTracking x{s}", ResidualRatioTracking(), s)]
    return det, mc


def bench(quick: bool = False):
    sections = []
    eff_rows = []
    for name, (medium, o, d, refkind) in scenes(quick).items():
        ref = reference(medium, o, d, refkind)
        det, mc = estimators(quick, medium)
        rows = []
        for label, est, spp in det + mc:
            f, args = run_estimator(medium, o, d, est, spp)
            mean, var, look = (np.asarray(a) for a in f(*args))
            rmse = float(np.sqrt(np.mean((mean - ref) ** 2)))
            sec = time_call(f, *args, repeats=3 if quick else 5)
            rows.append([label, rmse, sec / o.shape[0] * 1e6, float(look.mean()) * spp])
            if spp == max(s for _, _, s in mc) and "Tracking" in label:
                # cost to reach RMSE 0.01 over rays: spp = mean variance / eps^2
                eps = 0.01
                need = float(var.mean()) / eps**2
                eff_rows.append([name, label.split(" ")[0], float(var.mean()),
                                 float(look.mean()), need * float(look.mean())])
        # the global majorant (no coarse grid) for the grid scene, to show what the DDA buys
        if isinstance(medium, media.Grid):
            for cls in (DeltaTracking, RatioTracking):
                est = cls(majorant=8.0 * float(jnp.max(medium.density)))
                f, args = run_estimator(medium, o, d, est, 64)
                mean, var, look = (np.asarray(a) for a in f(*args))
                eff_rows.append([name, cls.__name__ + " (global majorant)", float(var.mean()),
                                 float(look.mean()), float(var.mean()) / 1e-4 * float(look.mean())])
        table = markdown_table(["estimator", "RMSE of T", "us per ray", "lookups per ray"], rows)
        sections.append(f"### {name} ({o.shape[0]} rays; reference: {refkind})\n\n{table}\n")
    eff = markdown_table(["scene", "tracker", "variance per sample", "lookups per sample",
                          "lookups per ray for RMSE 0.01"], eff_rows)
    return sections, eff


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="pmastro bench transmittance", description=__doc__)
    p.add_argument("--quick", action="store_true", help="fewer rays and samples (smoke run)")
    p.add_argument("--out", help="write the tables to this Markdown file")
    p.add_argument("--x64", action="store_true", help="run in float64")
    a = p.parse_args(argv)
    if a.x64:
        jax.config.update("jax_enable_x64", True)
    sections, eff = bench(a.quick)
    text = (f"## Transmittance estimators\n\nMachine: {machine_description()}\n"
            f"Command: `pmastro bench transmittance{' --quick' if a.quick else ''}"
            f"{' --x64' if a.x64 else ''}`\n\n"
            "Times are wall-clock per ray (all rays and samples in one jitted, vmapped call; "
            "compile time excluded; median of repeats). Tracking rows average `xN` "
            "independent estimates per ray; lookups count sigma_t evaluations.\n\n"
            + "\n".join(sections)
            + "\n### Density lookups per ray at equal RMSE (0.01), from the per-sample variance\n\n"
            + eff + "\n")
    print(text)
    if a.out:
        from ..io import atomic_write

        os.makedirs(os.path.dirname(os.path.abspath(a.out)), exist_ok=True)
        with atomic_write(a.out, "w") as f:
            f.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
