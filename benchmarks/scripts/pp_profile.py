"""Where the plane-parallel solver's time goes: jax.profiler trace of the shared-geometry
40-layer batch (8 wavelengths x 8 mu0, lax.map over wavelengths), self time per top-level op.

    python benchmarks/scripts/pp_profile.py [--nstr 16] [--grad] [--top 25]

Writes the trace under a temporary folder and prints, per call, each top-level XLA op's self
time (nested while-loop bodies are charged to their loop) and its share of the total.
"""

from __future__ import annotations

import argparse
import collections
import gzip
import json
import pathlib
import tempfile

import jax
import jax.numpy as jnp

jax.config.update("jax_enable_x64", True)

from pmastro.bench.planeparallel import DPHI, VIEW_MU, _scalar, shared_inputs_40  # noqa: E402
from pmastro.planeparallel import solve  # noqa: E402

_SKIP = ("Thunk", "Pjit", "$", "Common", "Parse")


def _self_times(trace, calls):
    ev = json.load(gzip.open(trace))
    ev = ev["traceEvents"] if isinstance(ev, dict) else ev
    spans = [e for e in ev if e.get("ph") == "X" and "dur" in e]
    by_thread = collections.defaultdict(list)
    for e in spans:
        by_thread[(e["pid"], e["tid"])].append(e)
    for es in by_thread.values():
        es.sort(key=lambda e: (e["ts"], -e["dur"]))
        stack = []
        for e in es:
            while stack and stack[-1]["ts"] + stack[-1]["dur"] <= e["ts"]:
                stack.pop()
            e["_self"] = e["dur"]
            e["_top"] = next((s["name"] for s in stack if not s["name"].startswith(_SKIP)),
                             e["name"])
            if stack:
                stack[-1]["_self"] -= e["dur"]
            stack.append(e)
    agg = collections.Counter()
    for e in spans:
        if not e["name"].startswith(_SKIP):
            agg[e["_top"]] += e["_self"] / calls / 1000.0  # ms per call
    return agg


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--nstr", type=int, default=16)
    ap.add_argument("--grad", action="store_true")
    ap.add_argument("--top", type=int, default=25)
    a = ap.parse_args()
    xs, mu0s, alb = shared_inputs_40()

    def f(lay, m, alb):
        return solve(lay, mu0=m, view_mu=VIEW_MU, view_dphi_deg=DPHI, albedo=alb, nstr=a.nstr)

    per = jax.vmap(f, in_axes=(None, 0, None))
    if a.grad:
        g = jax.grad(lambda x, al: jnp.sum(jax.vmap(lambda m: _scalar(f(x, m, al)))(mu0s)),
                     argnums=(0, 1))
        fn, args = jax.jit(lambda x, al: jax.lax.map(lambda t: g(*t), (x, al))), (xs, alb)
    else:
        fn = jax.jit(lambda x, m, al: jax.lax.map(lambda t: per(t[0], m, t[1]), (x, al)))
        args = (xs, mu0s, alb)
    jax.block_until_ready(fn(*args))
    jax.block_until_ready(fn(*args))
    calls = 3
    with tempfile.TemporaryDirectory() as d:
        with jax.profiler.trace(d, create_perfetto_trace=True):
            for _ in range(calls):
                jax.block_until_ready(fn(*args))
        trace = next(pathlib.Path(d).rglob("*perfetto_trace.json.gz"))
        agg = _self_times(trace, calls)
    total = sum(agg.values())
    print(f"nstr {a.nstr} {'gradient' if a.grad else 'forward'}: {total:.1f} ms of ops per "
          f"call (64 solves, under the profiler)")
    for name, ms in agg.most_common(a.top):
        print(f"{ms:8.2f} ms  {100 * ms / total:5.1f} %  {name}")


if __name__ == "__main__":
    main()
