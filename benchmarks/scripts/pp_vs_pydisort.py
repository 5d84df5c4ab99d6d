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


def _serve(timed):
    """A worker's loop: for each line "NSTR REPS" on stdin, one JSON line of ``timed(n, reps)``
    (per variant, the seconds per column or solve of each timed call)."""
    for line in sys.stdin:
        n, reps = map(int, line.split())
        print(json.dumps(timed(n, reps)), flush=True)


def _repeat(call, reps, per):
    ts = []
    for _ in range(reps):
        t = time.perf_counter()
        call()
        ts.append((time.perf_counter() - t) / per)
    return ts


def pydisort_worker():
    """In pydisort's venv: the columns of pydisort_timing.py (timing.json's settings)."""
    sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
    import pydisort_timing as P

    P.torch.set_num_threads(1)
    built = {}

    def timed(n, reps):
        out = {}
        with P.M._quiet_c_stderr():
            for ncol in (1, 64):
                if (n, ncol) not in built:
                    s, p, b = built[n, ncol] = P.build("d_earthlike_40layers_550nm", n, ncol)
                    s.forward(p, **b)
                    s.forward(p, **b)
                s, p, b = built[n, ncol]
                out[ncol] = _repeat(lambda s=s, p=p, b=b: s.forward(p, **b), reps, ncol)
        return out

    _serve(timed)


def pmastro_worker():
    """In pmastro's venv: the shared-geometry batch of ``pmastro bench planeparallel``."""
    import jax

    jax.config.update("jax_enable_x64", True)
    from pmastro.bench.planeparallel import _forty_layers, shared_batch, shared_inputs_40

    args = shared_inputs_40()
    built = {}

    def timed(n, reps):
        if n not in built:
            built[n] = shared_batch(_forty_layers(n))
            for f in built[n]:
                jax.block_until_ready(f(*args))
                jax.block_until_ready(f(*args))
        return {name: _repeat(lambda f=f: jax.block_until_ready(f(*args)), reps, 64)
                for name, f in zip(("vmap", "lax.map"), built[n], strict=True)}

    _serve(timed)


class Worker:
    def __init__(self, python, kind, core):
        self.p = subprocess.Popen(["taskset", "-c", str(core), python, __file__, "--worker",
                                   kind], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                  text=True, cwd=ROOT)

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
    ap.add_argument("--pydisort-python", help="python of pydisort's venv")
    ap.add_argument("--worker", choices=("pydisort", "pmastro"), help=argparse.SUPPRESS)
    ap.add_argument("--nstr", default="8,16,32")
    ap.add_argument("--rounds", type=int, default=9)
    ap.add_argument("--reps", type=int, default=3, help="timed calls per worker per round")
    ap.add_argument("--core", type=int, default=0)
    a = ap.parse_args()
    if a.worker:
        return (pydisort_worker if a.worker == "pydisort" else pmastro_worker)()
    if not a.pydisort_python:
        ap.error("--pydisort-python is required")
    pd = Worker(a.pydisort_python, "pydisort", a.core)
    pm = Worker(sys.executable, "pmastro", a.core)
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
