"""The block-tridiagonal sweeps of the plane-parallel solver alone, batched over the wavelengths
(vmap) or one wavelength at a time (lax.map): would the 40-layer batch gain from a batched
entry point that vmaps only the sweeps over the wavelengths?

    python benchmarks/scripts/pp_sweep_batch.py [NSTR ...]

Shapes of the shared-geometry 40-layer batch (8 wavelengths x 8 mu0, all nstr azimuthal modes
vmapped, blocks of size nstr): per wavelength and mode, the matrix sweep
(``_solver._block_tridiag_factor``) and the product sweeps for the beam (8 right-hand sides,
one per mu0, vmapped as in the solver) and the two diffuse sources
(``_solver._block_tridiag_apply``). Random well-conditioned blocks (identity + 0.1 x normal):
the sweeps' cost does not depend on the values. Prints the median time per call (15 calls,
the two variants interleaved) and per solve (64 solves per call).
"""

from __future__ import annotations

import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)

from pmastro.planeparallel import _solver as S  # noqa: E402

N_WL, N_MU0, N_LAYERS = 8, 8, 40


def inputs(nstr, seed=0):
    n, m = nstr // 2, nstr
    rng = np.random.default_rng(seed)
    mk = lambda *s: jnp.asarray(rng.standard_normal(s))
    diag = mk(N_WL, m, N_LAYERS, 2 * n, 2 * n) * 0.1 + jnp.eye(2 * n)
    low = mk(N_WL, m, N_LAYERS, n, 2 * n) * 0.1
    up = mk(N_WL, m, N_LAYERS, n, 2 * n) * 0.1
    beam = mk(N_WL, N_MU0, m, N_LAYERS, 2 * n, 1)
    diffuse = mk(N_WL, m, N_LAYERS, 2 * n, 2)
    return diag, low, up, beam, diffuse


def per_wavelength(diag, low, up, beam, diffuse):
    def mode(d, lo, u, rb, rd):
        fac = S._block_tridiag_factor(lo, d, u)
        return (jax.vmap(lambda r: S._block_tridiag_apply(fac, r))(rb),
                S._block_tridiag_apply(fac, rd))

    return jax.vmap(mode, in_axes=(0, 0, 0, 1, 0))(diag, low, up, beam, diffuse)


def main(argv=None):
    nstrs = [int(x) for x in (sys.argv[1:] if argv is None else argv)] or [8, 16]
    for nstr in nstrs:
        args = inputs(nstr)
        fns = {"lax.map": jax.jit(lambda *a: jax.lax.map(lambda t: per_wavelength(*t), a)),
               "vmap": jax.jit(jax.vmap(per_wavelength))}
        outs = [jax.block_until_ready(f(*args)) for f in fns.values()]
        diff = max(float(jnp.max(jnp.abs(a - b))) for a, b in
                   zip(jax.tree.leaves(outs[0]), jax.tree.leaves(outs[1]), strict=True))
        ts = {k: [] for k in fns}
        for _ in range(15):
            for k, f in fns.items():
                t0 = time.perf_counter()
                jax.block_until_ready(f(*args))
                ts[k].append(time.perf_counter() - t0)
        med = {k: float(np.median(v)) for k, v in ts.items()}
        print(f"nstr {nstr}: lax.map {med['lax.map']:.3e} s per call "
              f"({med['lax.map'] / 64:.2e} per solve), vmap {med['vmap']:.3e} s "
              f"({med['vmap'] / 64:.2e}); vmap / lax.map {med['vmap'] / med['lax.map']:.2f}; "
              f"largest difference of the solutions {diff:.1e}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
