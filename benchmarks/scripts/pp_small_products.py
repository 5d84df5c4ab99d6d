"""Batched products of small matrices on XLA:CPU: ``@`` (a batched dot) against a fused
broadcast-multiply-sum, at the plane-parallel solver's block sizes (n = nstr / 2 = 4, 8, 16),
for a batch of one wavelength's layers x modes (640) and for one loop step's modes (16).

    python benchmarks/scripts/pp_small_products.py

Each timing is one jitted call of ten products of the same shape (distinct operands), median of
60 calls, divided by ten. The solver's rule (``_solver._small``) is printed per shape.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)

from pmastro.bench.planeparallel import _median_time  # noqa: E402
from pmastro.planeparallel._solver import _small  # noqa: E402

SHAPES = [(4, 4, 4), (4, 4, 1), (4, 8, 8), (8, 4, 4), (8, 8, 8), (8, 8, 1), (8, 16, 16),
          (16, 16, 1), (16, 16, 16)]


def _ten(mm):
    return jax.jit(lambda a, bs: [mm(a * (1.0 + 0.1 * i), b) for i, b in enumerate(bs)])


def main():
    def bcast(x, y):
        return jnp.sum(x[..., :, :, None] * y[..., None, :, :], axis=-2)

    rng = np.random.default_rng(0)
    print("| batch | (i, k, j) | @ [us] | broadcast-sum [us] | @ / broadcast | solver uses |")
    print("| --- | --- | --- | --- | --- | --- |")
    for batch in (16, 640):
        for i, k, j in SHAPES:
            a = jnp.asarray(rng.standard_normal((batch, i, k)))
            bs = [jnp.asarray(rng.standard_normal((batch, k, j))) for _ in range(10)]
            t_dot = 1e6 * _median_time(_ten(jnp.matmul), (a, bs), 60) / 10
            t_bc = 1e6 * _median_time(_ten(bcast), (a, bs), 60) / 10
            use = "broadcast" if _small(i, k, j) else "@"
            print(f"| {batch} | ({i}, {k}, {j}) | {t_dot:.2f} | {t_bc:.2f} | "
                  f"{t_dot / t_bc:.2f} | {use} |", flush=True)


if __name__ == "__main__":
    main()
