"""Convergence with the stream count for strongly forward-scattering aerosol layers, and what
``pmastro planeparallel --nstr auto`` (the default) returns for them.

    python benchmarks/scripts/pp_forward.py [--ref-nstr 256]

One Henyey-Greenstein layer (g = 0.85 ... 0.98) in three geometries, the 6 x 3 view grid of the
DISORT reference cases, black surface. For each fixed nstr and for the automatic choice it prints
the largest difference of TOA reflectance and BOA diffuse radiance from the same solver at
``--ref-nstr`` streams, in units of the issue-4 rule (1 = 1e-3 relative, or 1e-6 absolute below
1e-3), and the streams the automatic choice used with its last measured change.

``--backward``: instead, strongly backward-peaked layers (HG g = -0.75 ... -0.99, tau 2, ssa
0.95, mu0 0.5, albedo 0.2, 6 view cosines from 0.02): error against nstr ``--ref-nstr`` and the
smallest TOA reflectance / BOA radiance at each nstr (delta-M, as DISORT, takes f = chi_nstr,
which is positive for even nstr also when g < 0), and the TOA upward flux.

``--reference-cases``: the 69 DISORT reference cases through ``--nstr auto``: streams used and
the largest difference from DISORT at nstr 128 (units of the rule), with the wall time.

``--coincidence``: the g = 0.85, tau = 0.3, mu0 = 0.3 case of the table at nstr 128 against
``--ref-nstr``, with and without the beam-eigenvalue coincidence shift of ``_solver.py``.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import time

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

from pmastro.planeparallel._cli import run_cases  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parents[2]


def _cases():
    with open(ROOT / "tests" / "data" / "disort" / "cases.json", encoding="utf-8") as fh:
        base = [c for c in json.load(fh) if c["id"] == "c_hg_g0.75_ssa0.999_tau8_mu0_0.5"][0]
    out = []
    for g in (0.85, 0.9, 0.95, 0.98):
        for ssa, tau, mu0 in ((0.999, 8.0, 0.5), (0.9, 1.0, 1.0), (0.9, 0.3, 0.3)):
            c = json.loads(json.dumps(base))
            c["id"] = f"g={g} ssa={ssa} tau={tau} mu0={mu0}"
            lay = c["inputs"]["layers"][0]
            lay.update(dtau=tau, ssa=ssa)
            lay["components"][0]["g"] = g
            c["inputs"]["mu0"] = mu0
            c.pop("outputs", None)
            out.append(c)
    return out


def _err(a, b):
    e = 0.0
    for key in ("toa_up_reflectance", "boa_down_diffuse_I"):
        x, y = np.asarray(a["outputs"][key], float), np.asarray(b["outputs"][key], float)
        big = np.abs(y) >= 1e-3
        e = max(e, float(np.max(np.where(big, np.abs(x - y) / np.where(big, np.abs(y), 1.0)
                                         / 1e-3, np.abs(x - y) / 1e-6))))
    return e


def backward(ref_nstr, fixed):
    from pmastro.planeparallel import layers_from_components, solve

    kw = dict(mu0=0.5, view_mu=[0.02, 0.1, 0.3, 0.5, 0.7, 1.0], view_dphi_deg=[0.0, 90.0, 180.0],
              albedo=0.2)
    print(f"# {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}; HG layer tau 2, ssa 0.95; "
          f"error against nstr {ref_nstr} (units of the 1e-3 rule) / smallest value")
    print("| g | " + " | ".join(f"nstr {n}" for n in fixed) + " | TOA up flux at nstr "
          + " / ".join(str(n) for n in fixed) + " |")
    print("| --- | " + " | ".join("---" for _ in fixed) + " | --- |")
    for g in (-0.75, -0.9, -0.95, -0.99):
        lay = layers_from_components([{"dtau": 2.0, "ssa": 0.95,
                                       "components": [{"kind": "hg", "g": g, "w": 1.0}]}])
        sols = {n: solve(lay, nstr=n, **kw) for n in fixed + [ref_nstr]}
        as_case = {n: {"outputs": {k: np.asarray(getattr(s, k)) for k in (
            "toa_up_reflectance", "boa_down_diffuse_I")}} for n, s in sols.items()}
        cells = []
        for n in fixed:
            lo = min(float(np.min(v)) for v in as_case[n]["outputs"].values())
            cells.append(f"{_err(as_case[n], as_case[ref_nstr]):.2g} / {lo:.2g}")
        flux = " / ".join(f"{float(sols[n].toa_up):.5f}" for n in fixed)
        print(f"| {g} | " + " | ".join(cells) + f" | {flux} |", flush=True)


def reference_cases():
    with open(ROOT / "tests" / "data" / "disort" / "cases.json", encoding="utf-8") as fh:
        cases = json.load(fh)
    t0 = time.time()
    got = run_cases(cases, "auto")
    used = {}
    for c in got:
        used[c["nstr_used"]] = used.get(c["nstr_used"], 0) + 1
    worst = max(_err(g, c) for g, c in zip(got, cases, strict=True))
    change = max(g["nstr_convergence"]["max_change"] for g in got)
    print(f"# {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}: {len(cases)} reference "
          f"cases, --nstr auto, {time.time() - t0:.0f} s; streams used {used}; largest "
          f"change at the last doubling {change:.2g} (relative); largest difference from "
          f"DISORT at nstr 128: {worst:.2g} (units of the 1e-3 rule)")


def coincidence(ref_nstr):
    import pmastro.planeparallel._solver as solver
    from pmastro.planeparallel import layers_from_components, solve

    lay = layers_from_components([{"dtau": 0.3, "ssa": 0.9,
                                   "components": [{"kind": "hg", "g": 0.85, "w": 1.0}]}])
    kw = dict(mu0=0.3, view_mu=[0.1, 0.2, 0.4, 0.6, 0.8, 1.0],
              view_dphi_deg=[0.0, 90.0, 180.0], albedo=0.0)
    keep = solver.MU0_COINCIDENCE
    try:
        for label, thr in (("with the shift", keep), ("without (threshold 1e-13)", 1e-13)):
            solver.MU0_COINCIDENCE = thr
            jax.clear_caches()
            a = {"outputs": {k: np.asarray(getattr(solve(lay, nstr=128, **kw), k))
                             for k in ("toa_up_reflectance", "boa_down_diffuse_I")}}
            b = {"outputs": {k: np.asarray(getattr(solve(lay, nstr=ref_nstr, **kw), k))
                             for k in ("toa_up_reflectance", "boa_down_diffuse_I")}}
            print(f"g=0.85 tau=0.3 mu0=0.3, nstr 128 vs {ref_nstr}, {label}: "
                  f"{_err(a, b):.2g} (units of the 1e-3 rule)", flush=True)
    finally:
        solver.MU0_COINCIDENCE = keep
        jax.clear_caches()


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--ref-nstr", type=int, default=256)
    ap.add_argument("--nstr", default="16,32,64,128")
    ap.add_argument("--backward", action="store_true")
    ap.add_argument("--reference-cases", action="store_true")
    ap.add_argument("--coincidence", action="store_true")
    a = ap.parse_args()
    if a.reference_cases:
        reference_cases()
        return
    if a.coincidence:
        coincidence(a.ref_nstr)
        return
    if a.backward:
        backward(a.ref_nstr, [int(x) for x in a.nstr.split(",")])
        return
    fixed = [int(x) for x in a.nstr.split(",")]
    cases = _cases()
    t0 = time.time()
    ref = run_cases(cases, a.ref_nstr)
    res = {n: run_cases(cases, n) for n in fixed}
    auto = run_cases(cases, "auto")
    print(f"# {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, {time.time() - t0:.0f} s; "
          f"error against nstr {a.ref_nstr}, units of the 1e-3 rule")
    print("| case | " + " | ".join(f"nstr {n}" for n in fixed)
          + " | auto: nstr used | auto: last change | auto: error |")
    print("| --- | " + " | ".join("---" for _ in fixed) + " | --- | --- | --- |")
    for i, c in enumerate(cases):
        cells = [f"{_err(res[n][i], ref[i]):.2g}" for n in fixed]
        info = auto[i]["nstr_convergence"]
        print(f"| {c['id']} | " + " | ".join(cells) + f" | {auto[i]['nstr_used']}"
              f"{'' if info['converged'] else ' (cap)'} | {info['max_change']:.1e} | "
              f"{_err(auto[i], ref[i]):.2g} |", flush=True)


if __name__ == "__main__":
    main()
