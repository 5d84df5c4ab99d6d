"""pydisort's speed on this machine, measured as ../shared/reference/disort/timing.json was:
the same solver set-up (``make_refs.build_solver``, ``make_refs.time_it``: 2 warm-up calls,
median of 21), one torch thread, the 12 reference cosines (6 up, 6 down) x 3 azimuths at TOA
and BOA, accur = 0 (every azimuthal mode). Cases: the 1-layer Rayleigh column (a) and the
40-layer Earth-like column at 550 nm (d). ``--ncol 64`` also times pydisort's own batch, 64
columns in one ``forward()`` call (mu0 0.3..0.9).

pydisort is an optional benchmark dependency (the extra ``disort`` of pyproject.toml). It
pins torch 2.10.0, which PyPI serves as a CUDA build (the venv is 7 GB), and pmastro needs none
of it, so install it in a venv of its own:

    python -m venv /tmp/pdvenv && /tmp/pdvenv/bin/pip install pydisort==1.8.13 numpy
    /tmp/pdvenv/bin/python benchmarks/scripts/pydisort_timing.py \
        -o benchmarks/refs/pydisort_timing_amd.json

``pmastro bench planeparallel --pydisort-timing FILE`` then compares against these medians
instead of timing.json's (which were measured on another machine).
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import platform
import subprocess
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT.parent / "shared" / "reference" / "disort"))

import make_refs as M  # noqa: E402
import torch  # noqa: E402


def cpu_name():
    """lscpu's model name, as ``pmastro.bench.planeparallel.machine`` (not imported: this
    script runs in pydisort's venv, which has no jax)."""
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True).stdout
        return next(ln.split(":", 1)[1].strip() for ln in out.splitlines()
                    if ln.startswith("Model name"))
    except Exception:  # noqa: BLE001 - best effort, for the header only
        return platform.processor()


CASES = {"a_rayleigh_1layer_tau0.25": (lambda: M.rayleigh_layers(0.25), False, 0.6, 0.25),
         "d_earthlike_40layers_550nm": (lambda: M.d_layers(550.0)[0], True, M.D_MU0, M.D_ALB)}


def build(case, nstr, ncol=1):
    """(solver, properties, boundary conditions) of ``case`` (a key of CASES) at ``nstr``
    streams, as timing.json's: one column (its mu0 and albedo) or ``ncol`` columns per call."""
    layers, corint, mu0, alb = CASES[case]
    kw = dict(mu0=mu0, albedo=alb) if ncol == 1 else dict(ncol=ncol)
    return M.build_solver(layers(), nstr, M.UMU_ALL, M.DPHI_VIEW, corint=corint, onlyfl=False,
                          accur=0.0, **kw)[:3]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--nstr", default="8,16,32")
    ap.add_argument("--ncol", type=int, default=64, help="0: no batched timing")
    ap.add_argument("--nrep", type=int, default=21)
    ap.add_argument("-o", "--output", required=True)
    a = ap.parse_args()
    torch.set_num_threads(1)
    nstrs = [int(x) for x in a.nstr.split(",")]
    rows = []
    with M._quiet_c_stderr():
        for cname in CASES:
            for n in nstrs:
                solver, prop, bc = build(cname, n)
                r = M.time_it(solver, prop, bc, a.nrep)
                r.update(case=cname, nstr=n, ncol=1)
                rows.append(r)
                print(f"{cname} nstr {n}: {r['median_s']:.3e} s per solve", flush=True)
                if a.ncol:
                    solver, prop, bc = build(cname, n, a.ncol)
                    r = M.time_it(solver, prop, bc, 5, warm=1)
                    r.update(case=cname, nstr=n, ncol=a.ncol,
                             per_column_median_s=r["median_s"] / a.ncol)
                    rows.append(r)
                    print(f"{cname} nstr {n}, {a.ncol} columns in one call: "
                          f"{r['per_column_median_s']:.3e} s per column", flush=True)
    meta = {"pydisort_version": M.pydisort.__version__, "torch_version": torch.__version__,
            "torch_threads": 1, "cpu": cpu_name(), "cpus": os.cpu_count(),
            "date_utc": time.strftime("%Y-%m-%d %H:%M", time.gmtime()),
            "mode": "intensities_12mu_x_3dphi_2levels, accur=0 (as timing.json)"}
    summary = {}
    for r in rows:
        key = f"{r['case']} | ncol={r['ncol']}"
        summary.setdefault(key, {})[str(r["nstr"])] = r.get("per_column_median_s",
                                                            r["median_s"])
    pathlib.Path(a.output).write_text(json.dumps({"meta": meta, "summary_median_s": summary,
                                                  "rows": rows}, indent=1) + "\n")
    print(f"wrote {a.output}")


if __name__ == "__main__":
    main()
