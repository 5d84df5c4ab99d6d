"""How well the stream-count rule of ``pmastro.auto.choose_planeparallel`` predicts its error, on
every DISORT reference case (the shared ones and tests/data/disort/more_cases.json).

For each case: TOA radiances at nstr 4, 8, ..., 128 (the auto ladder; 40-layer columns up to
``--nstr-max-layered``), the relative L2 change d_k from each rung to the next and the error e_k of
each rung against DISORT at nstr 128. Then, for each rule of predicting the error of the last
rung from the changes seen so far, the choice it makes at each tolerance, replayed on these
numbers (the rule of auto.py: the first rung whose predicted error is within SAFETY x tolerance,
after at least ``first`` rungs):

    python benchmarks/scripts/pp_auto_rates.py [--cache /tmp/pp_rates.npz]

Prints, per rule and tolerance: how many cases miss the tolerance (e > tol), how many are
under-predicted (predicted < measured) and by how much at worst, and the streams chosen
against the fewest that meet the tolerance. Then the convergence ratios r_k = d_k / d_{k-1} of
every case.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys

import numpy as np

from pmastro.auto import SAFETY, stream_error_estimate

ROOT = pathlib.Path(__file__).resolve().parents[2]
NSTRS = (4, 8, 16, 32, 64, 128)
TOLS = (1e-1, 3e-2, 1e-2, 3e-3, 1e-3)


def cases():
    out = []
    for f in (ROOT.parent / "shared/reference/disort/cases.json",
              ROOT / "tests/data/disort/more_cases.json"):
        if f.exists():
            out += json.loads(f.read_text())
        else:
            print(f"missing {f}", file=sys.stderr)
    return out


def radiances(cs, nmax_layered):
    import jax

    from pmastro.planeparallel import solve
    from pmastro.planeparallel._cli import parse_case

    jax.config.update("jax_enable_x64", True)
    sols, refs = {}, {}
    for i, c in enumerate(cs):
        lay, kw = parse_case(c, i)
        nmax = nmax_layered if len(c["inputs"]["layers"]) > 1 else NSTRS[-1]
        sols[c["id"]] = np.stack([np.asarray(solve(lay, nstr=n, **kw).toa_up_I)
                                  for n in NSTRS if n <= nmax])
        refs[c["id"]] = np.asarray(c["outputs"]["toa_up_I"])
        print(f"{i + 1}/{len(cs)} {c['id']}", file=sys.stderr, flush=True)
    return sols, refs


def rel(a, b):
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


# rules: diffs (d_0 .. d_k, k >= 0) -> predicted error of rung k + 1; auto.py's own is
# pmastro.auto.stream_error_estimate
def squared(diffs):
    """Exponential convergence in nstr (errors ~ exp(-c n)) on a doubling ladder: the next
    ratio is the square of the last, r_{k+1} = r_k^2 (clipped to [0, 0.75])."""
    if len(diffs) < 2:
        return stream_error_estimate(diffs)
    r = min((diffs[-1] / max(diffs[-2], 1e-300)) ** 2, 0.75)
    return diffs[-1] * r / (1 - r)


RULES = {"geometric r in [0.25, 0.75] (auto.py)": stream_error_estimate,
         "geometric r in [0.1, 0.75]": lambda d: stream_error_estimate(d, lo=0.1),
         "geometric r in [0.05, 0.75]": lambda d: stream_error_estimate(d, lo=0.05),
         "squared r_k^2": squared}


def replay(rule, d, e, tol, safety, first):
    """(index of the chosen rung or None, predicted error)."""
    for i in range(1, len(e)):
        err = rule(d[:i])
        if err <= safety * tol and i + 1 >= first:
            return i, err
    return None, float("nan")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--cache", default=None, help="npz of the radiances (made if missing)")
    ap.add_argument("--nstr-max-layered", type=int, default=64)
    ap.add_argument("--first", type=int, default=3)
    a = ap.parse_args()
    if a.cache and pathlib.Path(a.cache).exists():
        z = np.load(a.cache)
        sols = {k[2:]: z[k] for k in z.files if k.startswith("s_")}
        refs = {k[2:]: z[k] for k in z.files if k.startswith("r_")}
    else:
        sols, refs = radiances(cases(), a.nstr_max_layered)
        if a.cache:
            np.savez(a.cache, **{f"s_{k}": v for k, v in sols.items()},
                     **{f"r_{k}": v for k, v in refs.items()})
    d = {k: [rel(s[j], s[j + 1]) for j in range(len(s) - 1)] for k, s in sols.items()}
    e = {k: [rel(x, refs[k]) for x in s] for k, s in sols.items()}
    print(f"{len(sols)} cases, SAFETY {SAFETY}, first {a.first}")
    print("| rule | tol | missed (e > tol) | under-predicted | chosen nstr / fewest meeting tol "
          "(median, max) | not chosen (ladder ends) | worst measured / predicted |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for name, rule in RULES.items():
        for tol in TOLS:
            miss, under, ratio, none, worst = [], [], [], 0, 1.0
            for k in sols:
                i, p = replay(rule, d[k], e[k], tol, SAFETY, a.first)
                if i is None:
                    none += 1
                    continue
                if e[k][i] > tol:
                    miss.append(k)
                if p < e[k][i]:
                    under.append(k)
                    worst = max(worst, e[k][i] / max(p, 1e-300))
                ok = [j for j, x in enumerate(e[k]) if x <= tol]
                if ok:
                    ratio.append(NSTRS[i] / NSTRS[ok[0]])
            rs = f"{np.median(ratio):.2g}, {max(ratio):.2g}" if ratio else "-"
            print(f"| {name} | {tol:g} | {len(miss)} {' '.join(miss[:3])} | {len(under)} | "
                  f"{rs} | {none} | {worst:.2g} |")
    print()
    print("| case | e_k at nstr " + ", ".join(map(str, NSTRS)) + " | r_k = d_k / d_{k-1} |")
    print("| --- | --- | --- |")
    for k in sols:
        r = [d[k][j] / d[k][j - 1] for j in range(1, len(d[k]))]
        print(f"| {k} | {' '.join(f'{x:.1e}' for x in e[k])} | "
              f"{' '.join(f'{x:.2f}' for x in r)} |")


if __name__ == "__main__":
    main()
