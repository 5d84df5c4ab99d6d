"""More DISORT reference cases beyond the shared ones, made here with pydisort through the
shared generator's functions (``make_refs.slab_case``, ``make_refs.d_layers``, ``solve``,
``unpack``, ``atm_corr_block``, ``single_scatter``), in the schema of
``../shared/reference/disort/cases.json``. They are not the withheld cases
(tests/data/disort/PROVENANCE.md: HG g = 0.85 and the Earth-like column at 550 and 650 nm), which
stay for independent evaluation:

- Henyey-Greenstein slabs with g = 0.9 (ssa 0.9 / 0.999, tau 1 / 8, mu0 1 / 0.5), more strongly
  forward than any shared case, the reference at nstr 128 as for the g = 0.75 cases;
- the Earth-like 40-layer column of case d at 400 and 865 nm (the shared file has 450 nm):
  Lambertian albedo 0.1, mu0 0.7, delta-M and the Nakajima-Tanaka correction, nstr 128.

Needs pydisort (``benchmarks/scripts/pydisort_timing.py`` says how to install it). About four
minutes on the 2-core machine, most of it the 40-layer nstr 128 solves:

    /tmp/pdvenv/bin/python benchmarks/scripts/disort_more_cases.py \
        -o tests/data/disort/more_cases.json

``tests/planeparallel/test_pp_more_cases.py`` (slow) runs them through ``pmastro planeparallel``.
"""

from __future__ import annotations

import argparse
import json
import math
import pathlib
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT.parent / "shared" / "reference" / "disort"))

import make_refs as M  # noqa: E402


def d_case(lam, log, nstr=128):
    """The Earth-like column at ``lam`` nm, as the shared case d: outputs at nstr and the
    atmospheric-correction terms of the black-surface problem."""
    layers, tau_r, tau_a = M.d_layers(lam)
    mu0, alb = M.D_MU0, M.D_ALB
    flx, rad = M.solve(layers, mu0, nstr, albedo=alb, corint=True)
    out = M.unpack(flx, rad, mu0)
    flx0, rad0 = M.solve(layers, mu0, nstr, albedo=0.0, corint=True)
    ac = M.atm_corr_block(layers, nstr)
    e_in = mu0 * M.F0
    ac["T_mu0_total"] = float((flx0[1, 0] + flx0[1, 1]) / e_in)
    ac["T_mu0_direct"] = float(flx0[1, 0] / e_in)
    ac["T_mu0_diffuse"] = float(flx0[1, 1] / e_in)
    up = [M.UMU_ALL.index(m) for m in M.MU_VIEW]
    ac["path_reflectance"] = (math.pi * rad0[:, 0, up] / e_in).tolist()
    out["atm_correction"] = ac
    out.update(M.single_scatter(layers, mu0, albedo=alb))
    log(f"d_earthlike_{lam:g}nm: tau_rayleigh {tau_r:.5f}, tau_aerosol {tau_a:.5f}")
    return {"id": f"d_earthlike_{lam:g}nm",
            "description": f"the Earth-like 40-layer column of case d at {lam:g} nm "
                           f"(make_refs.d_layers), A = {alb:g}, mu0 = {mu0:g}",
            "inputs": M.common_inputs(layers, mu0, alb, {"wavelength_nm": lam,
                                                         "tau_rayleigh_column": tau_r,
                                                         "tau_aerosol_column": tau_a}),
            "outputs": out, "nstr_used": nstr}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("-o", "--output", required=True)
    ap.add_argument("--g", default="0.9")
    ap.add_argument("--wavelengths", default="400,865", help="nm, Earth-like column")
    ap.add_argument("--skip-d", action="store_true", help="no 40-layer cases")
    a = ap.parse_args()
    t0 = time.time()

    def log(msg):
        print(f"[{time.time() - t0:7.1f}s] {msg}", flush=True)

    nstrs = M.NSTR_ALL
    variants = [("deltaM_NT", True, True)]
    cases = []
    with M._quiet_c_stderr():
        for g in [float(x) for x in a.g.split(",")]:
            for w in [0.9, 0.999]:
                for tau in [1.0, 8.0]:
                    for mu0 in [1.0, 0.5]:
                        layers = [{"dtau": tau, "ssa": w,
                                   "components": [{"kind": "hg", "g": g, "w": 1.0}]}]
                        cid = f"c_hg_g{g:g}_ssa{w:g}_tau{tau:g}_mu0_{mu0:g}"
                        c = M.slab_case(cid, f"Henyey-Greenstein g={g:g} slab, ssa={w:g}, "
                                             f"tau={tau:g}, mu0={mu0:g}, black surface (A=0)",
                                        layers, mu0, nstrs, variants,
                                        {"delta_m": "on in the reference",
                                         "intensity_correction": "Nakajima-Tanaka TMS/IMS",
                                         "nmom": f"max(nstr, {M.HG_NMOM})"})
                        cases.append(c)
                        log(f"{cid}: {M.acc_short(c['est_rel_accuracy'])}")
        if not a.skip_d:
            for lam in [float(x) for x in a.wavelengths.split(",")]:
                cases.append(d_case(lam, log))
    for c in cases:
        c["inputs"]["code"] = M.meta()
    pathlib.Path(a.output).write_text(json.dumps(cases, indent=1) + "\n")
    log(f"wrote {a.output}: {len(cases)} cases")


if __name__ == "__main__":
    main()
