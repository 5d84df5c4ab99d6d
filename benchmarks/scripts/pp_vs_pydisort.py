"""pmastro against pydisort on this machine, timed in turn: the 40-layer throughput ratio.

This VM's speed moves by up to 2x within minutes (benchmarks/RESULTS_planeparallel.md), so
speed-ups from a pydisort run and a pmastro run made minutes apart move with it. Here both run
as long-lived worker processes, each on one core (``taskset -c CORE``), and the driver asks
them in turn, round by round, for a few timed calls; every round gives one ratio (pydisort's
median seconds per column over pmastro's median seconds per solve), and the table gives the
median ratio over the rounds and its range.

- pydisort (its own venv, see benchmarks/scripts/pydisort_timing.py): the Earth-like column at
  550 nm as in ../shared/reference/disort/timing.json (``make_refs.build_solver``, one torch
  thread, accur = 0, 12 cosines x 3 azimuths at TOA and BOA), one column per ``forward()``
  call and 64 columns per call; the faster of the two per round.
- pmastro: the shared-geometry 40-layer batch of ``pmastro bench planeparallel`` (8 wavelengths
  x 8 mu0), vmap and lax.map over wavelengths; the faster of the two per round.

    python benchmarks/scripts/pp_vs_pydisort.py --pydisort-python /tmp/pdvenv/bin/python \\
        [--nstr 8,16,32] [--rounds 9] [--reps 3] [--core 0]
"""

from __future__ import annotations

import argparse
import json
import pathlib
import statistics
import subprocess
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parents[2]

PYDISORT_WORKER = r"""
import json, pathlib, sys, time
sys.path.insert(0, str(pathlib.Path(sys.argv[1]) / "shared" / "reference" / "disort"))
import make_refs as M
import torch
torch.set_num_threads(1)
layers = M.d_layers(550.0)[0]
built = {}
def solver(n, ncol):
    if (n, ncol) not in built:
        kw = dict(mu0=M.D_MU0, albedo=M.D_ALB) if ncol == 1 else dict(ncol=ncol)
        with M._quiet_c_stderr():
            built[n, ncol] = M.build_solver(layers, n, M.UMU_ALL, M.DPHI_VIEW, corint=True,
                                            onlyfl=False, accur=0.0, **kw)[:3]
            s, p, b = built[n, ncol]
            s.forward(p, **b)
            s.forward(p, **b)
    return built[n, ncol]
for line in sys.stdin:
    n, reps = map(int, line.split())
    out = {}
    for ncol in (1, 64):
        s, p, b = solver(n, ncol)
        ts = []
        with M._quiet_c_stderr():
            for _ in range(reps):
                t = time.perf_counter()
                s.forward(p, **b)
                ts.append((time.perf_counter() - t) / ncol)
        out[ncol] = ts
    print(json.dumps(out), flush=True)
"""

PMASTRO_WORKER = r"""
import json, sys, time
import jax
jax.config.update("jax_enable_x64", True)
from pmastro.bench.planeparallel import _forty_layers, shared_inputs_40
xs, mu0s, alb = shared_inputs_40()
built = {}
def fns(n):
    if n not in built:
        per = jax.vmap(_forty_layers(n), in_axes=(None, 0, None))
        v = jax.jit(jax.vmap(per, in_axes=(0, None, 0)))
        m = jax.jit(lambda x, mu, a: jax.lax.map(lambda t: per(t[0], mu, t[1]), (x, a)))
        for f in (v, m):
            jax.block_until_ready(f(xs, mu0s, alb))
            jax.block_until_ready(f(xs, mu0s, alb))
        built[n] = (v, m)
    return built[n]
for line in sys.stdin:
    n, reps = map(int, line.split())
    out = {}
    for name, f in zip(("vmap", "lax.map"), fns(n)):
        ts = []
        for _ in range(reps):
            t = time.perf_counter()
            jax.block_until_ready(f(xs, mu0s, alb))
            ts.append((time.perf_counter() - t) / 64)
        out[name] = ts
    print(json.dumps(out), flush=True)
"""


class Worker:
    def __init__(self, python, code, core, args=()):
        self.p = subprocess.Popen(["taskset", "-c", str(core), python, "-c", code, *args],
                                  stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
                                  cwd=ROOT)

    def ask(self, n, reps):
        self.p.stdin.write(f"{n} {reps}\n")
        self.p.stdin.flush()
        line = self.p.stdout.readline()
        if not line:
            raise RuntimeError("a worker stopped (see its stderr above)")
        return {k: statistics.median(v) for k, v in json.loads(line).items()}

    def close(self):
        self.p.stdin.close()
        self.p.wait()


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--pydisort-python", required=True, help="python of pydisort's venv")
    ap.add_argument("--nstr", default="8,16,32")
    ap.add_argument("--rounds", type=int, default=9)
    ap.add_argument("--reps", type=int, default=3, help="timed calls per worker per round")
    ap.add_argument("--core", type=int, default=0)
    a = ap.parse_args()
    pd = Worker(a.pydisort_python, PYDISORT_WORKER, a.core, (str(ROOT.parent),))
    pm = Worker(sys.executable, PMASTRO_WORKER, a.core)
    print(f"# {time.strftime('%Y-%m-%d %H:%M', time.gmtime())} UTC, one core ({a.core}), "
          f"{a.rounds} rounds x {a.reps} calls per worker")
    print("| nstr | pydisort s per column (median of rounds; 1 / 64 per call) | pmastro s per "
          "solve (median of rounds; vmap / lax.map) | speed-up: median over rounds (range) |")
    print("| --- | --- | --- | --- |")
    try:
        for n in (int(x) for x in a.nstr.split(",")):
            rows = []
            for _ in range(a.rounds):
                p = pd.ask(n, a.reps)
                m = pm.ask(n, a.reps)
                rows.append((p, m, min(p.values()) / min(m.values())))

            def med(key, i, rows=rows):
                return statistics.median(r[i][key] for r in rows)

            ratios = [r[2] for r in rows]
            print(f"| {n} | {med('1', 0):.3e} / {med('64', 0):.3e} | {med('vmap', 1):.3e} / "
                  f"{med('lax.map', 1):.3e} | {statistics.median(ratios):.1f}x "
                  f"({min(ratios):.1f}-{max(ratios):.1f}) |", flush=True)
    finally:
        pd.close()
        pm.close()


if __name__ == "__main__":
    main()
