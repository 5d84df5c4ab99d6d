"""Plane-parallel solver with fewer azimuthal modes than streams: error and speed.

    python benchmarks/scripts/pp_modes.py [--nstr-error 8,16,32] [--nstr-speed 8,16] [--reps 7]

Error: largest relative error over the 6 x 3 view grid of TOA reflectance and BOA diffuse
radiance against the DISORT nstr = 128 references (tests/data/disort/cases.json), for the
azimuth-dependent cases (Henyey-Greenstein mu0 = 0.5, Earth-like 450 nm), at n_modes = nstr/4,
nstr/2, 3 nstr/4, nstr. Speed: the shared-geometry 40-layer batch of `pmastro bench
planeparallel` (8 wavelengths x 8 mu0, best of vmap / lax.map over wavelengths), per solve.
"""

from __future__ import annotations

import argparse
import json
import pathlib

import jax
import numpy as np

jax.config.update("jax_enable_x64", True)

from pmastro.bench.planeparallel import DPHI, VIEW_MU, _median_time, shared_inputs_40  # noqa: E402
from pmastro.planeparallel import solve  # noqa: E402
from pmastro.planeparallel._cli import parse_case  # noqa: E402

CASES = pathlib.Path(__file__).resolve().parents[2] / "tests" / "data" / "disort" / "cases.json"


def _err(sol, ref):
    out = 0.0
    for k in ("toa_up_reflectance", "boa_down_diffuse_I"):
        a, b = np.asarray(getattr(sol, k)), np.asarray(ref[k])
        out = max(out, float(np.max(np.abs(a - b) / np.abs(b))))
    return out


def _modes(nstr):
    return sorted({nstr // 4, nstr // 2, 3 * nstr // 4, nstr})


def error_table(nstrs):
    cases = [c for c in json.loads(CASES.read_text()) if c["id"].startswith("d_")
             or (c["id"].startswith("c_") and c["inputs"]["mu0"] != 1.0)]
    print("| case | nstr | " + " | ".join(f"M = {f}" for f in ("nstr/4", "nstr/2", "3nstr/4",
                                                             "nstr")) + " |")
    print("| --- | --- | --- | --- | --- | --- |")
    for n in nstrs:
        for c in cases:
            lay, kw = parse_case(c, 0)
            errs = [_err(solve(lay, nstr=n, n_modes=m, **kw), c["outputs"]) for m in _modes(n)]
            print(f"| {c['id']} | {n} | " + " | ".join(f"{e:.1e}" for e in errs) + " |",
                  flush=True)


def speed_table(nstrs, reps):
    xs, mu0s, alb = shared_inputs_40()
    print("| nstr | n_modes | per solve [s], best of vmap / lax.map | vs all modes |")
    print("| --- | --- | --- | --- |")
    for n in nstrs:
        full = None
        for m in reversed(_modes(n)):
            def f(lay, mu0, a, m=m, n=n):
                return solve(lay, mu0=mu0, view_mu=VIEW_MU, view_dphi_deg=DPHI, albedo=a,
                             nstr=n, n_modes=m)

            per = jax.vmap(f, in_axes=(None, 0, None))

            def mapped(x, mu, a, per=per):
                return jax.lax.map(lambda p: per(p[0], mu, p[1]), (x, a))

            sv = jax.jit(jax.vmap(per, in_axes=(0, None, 0)))
            sm = jax.jit(mapped)
            args = (xs, mu0s, alb)
            sec = min(_median_time(sv, args, reps), _median_time(sm, args, reps)) / 64
            full = sec if full is None else full
            print(f"| {n} | {m} | {sec:.2e} | {full / sec:.2f}x |", flush=True)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--nstr-error", default="8,16,32")
    ap.add_argument("--nstr-speed", default="8,16")
    ap.add_argument("--reps", type=int, default=7)
    a = ap.parse_args()
    ints = lambda s: [int(x) for x in s.split(",") if x]
    if a.nstr_error:
        error_table(ints(a.nstr_error))
    if a.nstr_speed:
        speed_table(ints(a.nstr_speed), a.reps)


if __name__ == "__main__":
    main()
