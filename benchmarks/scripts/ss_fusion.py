"""How often XLA evaluates the camera nodes' positions in one single-scattering radiance call.

    taskset -c 0 python benchmarks/scripts/ss_fusion.py

The report's homog-single scene (equiangular nodes: ``t = tc + b tan(phi)``), 64 nodes, 8192
rays vmapped in one jitted call, float64 as the report. Prints, for the step rule as it is
(``_exp_step_sum``) and for the midpoint rule patched in (``sum c exp(-phi)``), the number of
``tan`` instructions in the compiled HLO (each one evaluates all 8192 x 64 nodes) and the best
of three calls. A ``tan`` count above the midpoint rule's means XLA fused the node
computation into several consumers (it did, 10 against 2, while the rule read its neighbours
through shifted copies). Run in a worktree of an earlier commit (``PYTHONPATH=<worktree>``)
to compare.
"""

from __future__ import annotations

import re
import sys
import time

import jax
import jax.numpy as jnp

jax.config.update("jax_enable_x64", True)

from pmastro.bench import report  # noqa: E402
from pmastro.integrators import SingleScattering  # noqa: E402
from pmastro.integrators import _deterministic as D  # noqa: E402


def measure(label):
    scene = report.homog_scene()
    integ = SingleScattering(64, sampling="equiangular")
    o = jnp.tile(jnp.array([[0.0, 0.0, 4.0]]), (8192, 1))
    d = jnp.tile(jnp.array([[0.0, 0.0, -1.0]]), (8192, 1))
    f = jax.jit(jax.vmap(lambda o, d: integ.radiance(scene, o, d, None, None)))
    hlo = f.lower(o, d).compile().as_text()
    f(o, d).block_until_ready()
    ts = []
    for _ in range(3):
        t0 = time.perf_counter()
        f(o, d).block_until_ready()
        ts.append(time.perf_counter() - t0)
    print(f"{label}: {len(re.findall(r' tan[(]', hlo))} tan, {min(ts) * 1e3:.1f} ms", flush=True)


def main():
    measure("step rule")
    D._exp_step_sum = lambda c, phi: jnp.sum(c * jnp.exp(-phi), axis=0)
    measure("midpoint rule")
    return 0


if __name__ == "__main__":
    sys.exit(main())
