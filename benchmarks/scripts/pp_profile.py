"""Where the plane-parallel solver's time goes: jax.profiler trace of the shared-geometry
40-layer batch (8 wavelengths x 8 mu0, lax.map over wavelengths), self time per top-level op.

    python benchmarks/scripts/pp_profile.py [--nstr 16] [--grad] [--top 25] [--vmap] [--by-line]
        [--set _api.STACK_PHASES=False ...]

Writes the trace under a temporary folder and prints, per call, each top-level XLA op's self
time (nested while-loop bodies are charged to their loop) and its share of the total.
``--by-line`` charges every op, loop bodies included, to the innermost pmastro source line it
was traced from (the stack-frame tables of the compiled HLO) and prints how many times ops of
that line ran per call: on XLA:CPU many small ops cost more than their arithmetic. ``--vmap``
vmaps over the wavelengths instead of mapping over them. ``--set MODULE.CONST=VALUE`` sets a
module constant of ``pmastro.planeparallel`` before tracing (as ``pp_variants.py``).
"""

from __future__ import annotations

import argparse
import collections
import gzip
import json
import pathlib
import re
import tempfile

import jax
import jax.numpy as jnp

jax.config.update("jax_enable_x64", True)

from pmastro import planeparallel  # noqa: E402
from pmastro.bench.planeparallel import DPHI, VIEW_MU, _scalar, shared_inputs_40  # noqa: E402
from pmastro.planeparallel import solve  # noqa: E402

_SKIP = ("Thunk", "Pjit", "$", "Common", "Parse")


def _source_lines(hlo):
    """HLO instruction name -> "file:line function" of the innermost pmastro frame."""
    def table(name):
        block = hlo.split("\n" + name + "\n", 1)[1].split("\n\n", 1)[0]
        return [ln for ln in block.splitlines() if ln.strip()]

    def fields(ln):
        return int(ln.split()[0]), dict(re.findall(r"(\w+)=(\w+)", ln))

    files = {int(ln.split()[0]): ln.split(None, 1)[1].strip('"') for ln in table("FileNames")}
    funcs = {int(ln.split()[0]): ln.split(None, 1)[1].strip('"')
             for ln in table("FunctionNames")}
    locs = {}
    for ln in table("FileLocations"):
        i, d = fields(ln)
        locs[i] = (files[int(d["file_name_id"])], funcs[int(d["function_name_id"])], d["line"])
    frames = {}
    for ln in table("StackFrames"):
        i, d = fields(ln)
        frames[i] = (int(d["file_location_id"]), int(d["parent_frame_id"]))
    out = {}
    for ln in hlo.splitlines():
        m = re.match(r"\s*(?:ROOT )?%([\w.\-]+) = .*stack_frame_id=(\d+)", ln)
        if not m:
            continue
        fid = int(m.group(2))
        while fid in frames:
            loc, parent = frames[fid]
            path, func, line = locs[loc]
            if "pmastro" in path:
                out[m.group(1)] = f"{pathlib.Path(path).name}:{line} {func}"
                break
            if parent == fid:
                break
            fid = parent
    return out


def _self_times(trace, calls, by_line=None):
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
    count = collections.Counter()
    for e in spans:
        if not e["name"].startswith(_SKIP):
            key = e["_top"] if by_line is None else by_line.get(e["name"], "(no pmastro line) "
                                                                 + e["name"].split(".")[0])
            agg[key] += e["_self"] / calls / 1000.0  # ms per call
            count[key] += 1.0 / calls
    return agg, count


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--nstr", type=int, default=16)
    ap.add_argument("--grad", action="store_true")
    ap.add_argument("--top", type=int, default=25)
    ap.add_argument("--vmap", action="store_true", help="vmap over wavelengths, not lax.map")
    ap.add_argument("--by-line", action="store_true", help="charge ops to pmastro source lines")
    ap.add_argument("--set", action="append", default=[], metavar="MODULE.CONST=VALUE")
    a = ap.parse_args()
    for spec in a.set:
        name, _, value = spec.partition("=")
        mod, _, attr = name.rpartition(".")
        setattr(getattr(planeparallel, mod or "_solver"), attr, eval(value))
    xs, mu0s, alb = shared_inputs_40()

    def f(lay, m, alb):
        return solve(lay, mu0=m, view_mu=VIEW_MU, view_dphi_deg=DPHI, albedo=alb, nstr=a.nstr)

    per = jax.vmap(f, in_axes=(None, 0, None))
    if a.grad:
        g = jax.grad(lambda x, al: jnp.sum(jax.vmap(lambda m: _scalar(f(x, m, al)))(mu0s)),
                     argnums=(0, 1))
        fn, args = jax.jit(lambda x, al: jax.lax.map(lambda t: g(*t), (x, al))), (xs, alb)
    else:
        if a.vmap:
            fn = jax.jit(lambda x, m, al: jax.vmap(lambda xi, ai: per(xi, m, ai))(x, al))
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
        by_line = _source_lines(fn.lower(*args).compile().as_text()) if a.by_line else None
        agg, count = _self_times(trace, calls, by_line)
    total = sum(agg.values())
    print(f"nstr {a.nstr} {'gradient' if a.grad else 'forward'}: {total:.1f} ms of ops per "
          f"call (64 solves, under the profiler), {sum(count.values()):.0f} op executions")
    for name, ms in agg.most_common(a.top):
        print(f"{ms:8.2f} ms  {100 * ms / total:5.1f} %  {count[name]:7.0f} x  {name}")


if __name__ == "__main__":
    main()
