"""Compile and run time of one solve with the small eliminations unrolled or in a loop
(``pmastro._linalg.UNROLL_MAX``, default 32: nstr 128 in a loop, nstr 64 unrolled): one HG
layer at nstr 128 and the 40-layer atmosphere at nstr 64 (n = nstr / 2).

    python benchmarks/scripts/pp_compile.py
"""

from __future__ import annotations

import statistics
import time

import jax

jax.config.update("jax_enable_x64", True)

import pmastro._linalg as linalg  # noqa: E402
from pmastro.planeparallel import Atmosphere, layers_from_components, solve  # noqa: E402

KW = dict(mu0=0.6, view_mu=[0.1, 0.2, 0.4, 0.6, 0.8, 1.0], view_dphi_deg=[0.0, 90.0, 180.0])


def main():
    hg = layers_from_components([{"dtau": 1.0, "ssa": 0.9,
                                  "components": [{"kind": "hg", "g": 0.85, "w": 1.0}]}])
    keep = linalg.UNROLL_MAX
    print("| column | nstr | eliminations | first call (compile) [s] | run [s] |")
    print("| --- | --- | --- | --- | --- |")
    try:
        cols = (("1 HG layer", hg, 128), ("40 layers", Atmosphere().layers(550.0), 64))
        for name, lay, n in cols:
            for label, um in (("in a loop", n // 2 - 1), ("unrolled", 10 ** 6)):
                linalg.UNROLL_MAX = um
                jax.clear_caches()
                t = time.perf_counter()
                jax.block_until_ready(solve(lay, nstr=n, **KW).toa_up_I)
                first = time.perf_counter() - t
                ts = []
                for _ in range(3):
                    t = time.perf_counter()
                    jax.block_until_ready(solve(lay, nstr=n, **KW).toa_up_I)
                    ts.append(time.perf_counter() - t)
                print(f"| {name} | {n} | {label} | {first:.1f} | {statistics.median(ts):.2f} |",
                      flush=True)
    finally:
        linalg.UNROLL_MAX = keep


if __name__ == "__main__":
    main()
