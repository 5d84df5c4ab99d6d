"""Solver variants against each other in one process: the shared-geometry 40-layer batch
(8 wavelengths x 8 mu0, as `pmastro bench planeparallel --shared-nstr-40`) with module
constants of ``pmastro.planeparallel._solver`` set per variant before tracing.

    python benchmarks/scripts/pp_variants.py [--grad] NSTRS NAME:CONST=VALUE[,CONST=VALUE] ...

e.g. ``python benchmarks/scripts/pp_variants.py 32,64 all:MODE_CHUNK_FROM=10**9 \\
c4:MODE_CHUNK=4,MODE_CHUNK_FROM=0 c8:MODE_CHUNK=8,MODE_CHUNK_FROM=0``. Every variant starts
from the module's defaults; JAX's caches are cleared between variants; the timed calls are
interleaved (11 rounds) so that a drift in the machine's speed hits all variants alike. Prints
each variant's largest relative difference of the TOA reflectance from the first variant and
the median time per solve under lax.map over the wavelengths (the faster batching at 40 layers),
and the time each variant took to trace and compile.
``--grad`` times instead the gradient the benchmark times (reverse mode of the summed outputs
w.r.t. every leaf of each wavelength's layers and its albedo). A constant of another module of
``pmastro.planeparallel`` is named with its module, e.g. ``_api.STACK_PHASES=False``.
"""

from __future__ import annotations

import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)

from pmastro import planeparallel  # noqa: E402
from pmastro.bench.planeparallel import DPHI, VIEW_MU, _scalar, shared_inputs_40  # noqa: E402
from pmastro.planeparallel import _solver as S  # noqa: E402
from pmastro.planeparallel import solve  # noqa: E402


def _owner(name):
    """(module, attribute) for ``CONST`` (in ``_solver``) or ``_module.CONST``."""
    mod, _, attr = name.rpartition(".")
    return (getattr(planeparallel, mod) if mod else S), attr


def _set(name, value):
    setattr(*_owner(name), value)


def main():
    args = sys.argv[1:]
    grad = args[0] == "--grad"
    args = args[1:] if grad else args
    nstrs = [int(x) for x in args[0].split(",")]
    variants = {}
    for spec in args[1:]:
        name, _, kv = spec.partition(":")
        variants[name] = {k: eval(v) for k, v in (i.split("=") for i in kv.split(",") if i)}
    defaults = {k: getattr(*_owner(k)) for d in variants.values() for k in d}
    xs, mu0s, alb = shared_inputs_40()
    for nstr in nstrs:
        fns = {}
        for name, consts in variants.items():
            for k, v in {**defaults, **consts}.items():
                _set(k, v)
            jax.clear_caches()

            def f(lay, m, al, nstr=nstr):
                return solve(lay, mu0=m, view_mu=VIEW_MU, view_dphi_deg=DPHI, albedo=al,
                             nstr=nstr)

            per = jax.vmap(f, in_axes=(None, 0, None))
            if grad:
                def total(x, m, al):
                    return jnp.sum(jax.vmap(lambda mi: _scalar(f(x, mi, al)))(m))

                one = jax.grad(total, argnums=(0, 2))
            else:
                one = per

            def fn(x, m, al, one=one):
                return jax.lax.map(lambda t: one(t[0], m, t[1]), (x, al))

            t0 = time.perf_counter()
            fns[name] = jax.jit(fn).lower(xs, mu0s, alb).compile()
            print(f"nstr {nstr} {name}: traced and compiled in {time.perf_counter() - t0:.1f} s",
                  flush=True)
        for k, v in defaults.items():
            _set(k, v)
        ref = None
        for name, fn in fns.items():
            out = jax.block_until_ready(fn(xs, mu0s, alb))
            r = (np.concatenate([np.ravel(v) for v in jax.tree.leaves(out)]) if grad
                 else np.asarray(out.toa_up_reflectance))
            ref = r if ref is None else ref
            what = "gradient" if grad else "TOA reflectance"
            print(f"nstr {nstr} {name}: max rel. diff of {what} from "
                  f"{next(iter(fns))}: {float(np.max(np.abs(r - ref) / np.abs(ref))):.1e}")
        ts = {k: [] for k in fns}
        for _ in range(11):
            for name, fn in fns.items():
                t0 = time.perf_counter()
                jax.block_until_ready(fn(xs, mu0s, alb))
                ts[name].append(time.perf_counter() - t0)
        base = np.median(ts[next(iter(fns))])
        for name in fns:
            med = np.median(ts[name])
            print(f"nstr {nstr} {name}: {med / 64:.3e} s per solve (min {min(ts[name]) / 64:.3e}),"
                  f" {base / med:.2f}x the first", flush=True)


if __name__ == "__main__":
    main()
