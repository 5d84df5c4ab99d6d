"""Wall time of one small plane-parallel solve from Python (the report's slab: DISORT case
c_hg_g0.75_ssa0.9_tau1_mu0_0.5, 6 view cosines x 3 azimuths), where the input checks and
conversions weigh as much as the solve: medians of interleaved calls.

    python benchmarks/scripts/pp_single_overhead.py [--reps 40]

Run it in two checkouts to compare them (the figures in benchmarks/RESULTS_planeparallel.md
alternate the two, three runs each).
"""

import argparse
import time

import jax
import numpy as np

jax.config.update("jax_enable_x64", True)

from pmastro.bench.report import _slab_case  # noqa: E402
from pmastro.planeparallel import solve  # noqa: E402
from pmastro.planeparallel._cli import parse_case  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--reps", type=int, default=40)
    a = ap.parse_args()
    lay, kw = parse_case(_slab_case(), 0)
    fs = {n: (lambda n=n: np.asarray(solve(lay, nstr=n, **kw).toa_up_I)) for n in (4, 8, 16, 32)}
    for f in fs.values():
        f()
        f()
    ts = {n: [] for n in fs}
    for _ in range(a.reps):
        for n, f in fs.items():
            t0 = time.perf_counter()
            f()
            ts[n].append(time.perf_counter() - t0)
    print(" ".join(f"nstr {n}: {np.median(v) * 1e3:.2f} ms" for n, v in ts.items()))


if __name__ == "__main__":
    main()
