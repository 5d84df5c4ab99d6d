"""Before/after measurements of two plane-parallel changes of 2026-12-18, in one process.

    python benchmarks/scripts/pp_ab.py [--reps 9]

1. TMS with n_modes < nstr: the radiance change from 16 to 4 / 8 / 12 modes (two HG layers,
   ssa = 0.01, the geometry of tests/planeparallel/test_pp_modes.py), relative to I and to the
   multiply scattered share |I - I_single|, with the current correction and with the previous one
   (the full Legendre series subtracted whatever the modes; patched in here).
2. HG moments: compile and run time of the shared-geometry 40-layer gradient at nstr 8 with the
   elementwise derivative and with the previous plain cumulative product (patched in).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)

import pmastro.phase._hg as hg  # noqa: E402
import pmastro.planeparallel._solver as solver  # noqa: E402
from pmastro.bench.planeparallel import DPHI, VIEW_MU, _scalar, shared_inputs_40  # noqa: E402
from pmastro.planeparallel import solve  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "tests" / "planeparallel"))
from test_pp_modes import _solve  # noqa: E402


def tms_table():
    new = solver._nt_corrections
    for label, fn in (("current", new),
                      ("previous", lambda *a, modes=None, **k: new(*a, **k))):
        solver._nt_corrections = fn
        jax.clear_caches()
        full = _solve(0.01, None)
        i_full = np.asarray(full.toa_up_I)
        ms = np.abs(i_full - np.asarray(full.toa_up_I_single_scatter))
        for m in (4, 8, 12):
            d = np.abs(np.asarray(_solve(0.01, m).toa_up_I) - i_full)
            print(f"| {label} | {m} | {np.max(d / i_full):.2e} | {np.max(d / ms):.2e} |",
                  flush=True)
    solver._nt_corrections = new
    jax.clear_caches()


def _previous_hg(g, n):
    ones = jnp.ones((1,), dtype=jnp.result_type(g))
    return jnp.cumprod(jnp.concatenate([ones, jnp.broadcast_to(g, (max(n - 1, 0),))]))[:n]


def hg_table(reps):
    xs, mu0s, alb = shared_inputs_40()

    def f(lay, m, a):
        return solve(lay, mu0=m, view_mu=VIEW_MU, view_dphi_deg=DPHI, albedo=a, nstr=8)

    def build():
        g = jax.grad(lambda x, a: jnp.sum(jax.vmap(lambda m: _scalar(f(x, m, a)))(mu0s)),
                     argnums=(0, 1))
        fn = jax.jit(lambda x, a: jax.lax.map(lambda t: g(*t), (x, a)))
        t0 = time.perf_counter()
        comp = fn.lower(xs, alb).compile()
        return comp, time.perf_counter() - t0

    current = hg._hg_legendre
    fns = {}
    for label, impl in (("current", current), ("previous", _previous_hg)):
        hg._hg_legendre = impl
        jax.clear_caches()
        fns[label] = build()
    hg._hg_legendre = current
    outs = {k: jax.tree_util.tree_leaves(c(xs, alb)) for k, (c, _) in fns.items()}
    diff = max(float(np.max(np.abs(a - b)) / max(float(np.max(np.abs(b))), 1e-300))
               for a, b in zip(outs["current"], outs["previous"], strict=True))
    ts = {k: [] for k in fns}
    for _ in range(reps):
        for k, (c, _) in fns.items():
            t = time.perf_counter()
            jax.block_until_ready(c(xs, alb))
            ts[k].append(time.perf_counter() - t)
    for k, (_, tc) in fns.items():
        print(f"| {k} | {tc:.1f} | {statistics.median(ts[k]):.3e} |", flush=True)
    print(f"largest relative difference of the gradients (per leaf): {diff:.1e}")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--reps", type=int, default=9)
    a = ap.parse_args()
    print("| TMS | n_modes | max change / I | max change / multiply scattered share |")
    print("| --- | --- | --- | --- |")
    tms_table()
    print("\n| HG moments | gradient compile [s] | gradient run, 64 solves [s] |")
    print("| --- | --- | --- |")
    hg_table(a.reps)


if __name__ == "__main__":
    main()
