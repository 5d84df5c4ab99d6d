"""Run in a subprocess with JAX_ENABLE_X64=0 by test_pp_float32.py: the solver in float32 on the
DISORT reference cases, the hard cases of test_pp_hard.py and a gradient. Prints one JSON line."""

import json
import sys

import jax
import jax.numpy as jnp
import numpy as np

from pmastro.phase import HenyeyGreenstein, Rayleigh
from pmastro.planeparallel import Layers, layers_from_components, solve

KEYS = ("toa_up_reflectance", "boa_down_diffuse_I", "toa_up", "boa_diffuse_down", "T_up",
        "path_reflectance", "S_bottom", "T_mu0_total")


def grad_loss(tau, ssa, g, alb):
    """The scalar whose gradient is compared with float64 (test_pp_float32.py)."""
    lay = Layers(tau, ssa, phase=HenyeyGreenstein(g))
    s = solve(lay, mu0=0.5, view_mu=[0.2, 1.0], view_dphi_deg=[0.0], albedo=alb, nstr=16)
    return jnp.sum(s.toa_up_reflectance) + s.boa_diffuse_down


def grad_args():
    return (jnp.asarray([0.5, 2.0]), jnp.asarray([0.9, 1.0]), jnp.asarray(0.7),
            jnp.asarray(0.3))


def main(path, with_cases=True, with_rest=True):
    """``with_cases``: the DISORT reference cases; ``with_rest``: the hard cases and the
    gradient (test_pp_float32.py runs the two parts in separate tests)."""
    with open(path, encoding="utf-8") as fh:
        cases = json.load(fh) if with_cases else []
    worst, where, nonfinite, dtypes = 0.0, None, [], set()
    for c in cases:
        inp = c["inputs"]
        s = solve(layers_from_components(inp["layers"]), mu0=inp["mu0"], view_mu=inp["view_mu"],
                  view_dphi_deg=inp["view_dphi_deg"], albedo=inp["surface"]["albedo"], nstr=32)
        dtypes.add(str(s.toa_up_I.dtype))
        for k in KEYS:
            if not np.all(np.isfinite(np.asarray(getattr(s, k)))):
                nonfinite.append((c["id"], k))
        o = c["outputs"]
        for k in ("toa_up_reflectance", "boa_down_diffuse_I"):
            a, b = np.asarray(getattr(s, k), float), np.asarray(o[k], float)
            e = float(np.max(np.abs(a - b) / np.maximum(np.abs(b), 1e-3)))
            if e > worst:
                worst, where = e, f"{c['id']} {k}"
    # hard cases: ssa = 1 exactly, mu0 = mu = 0.02, tau 50 and 1e-8
    hard = []
    for phase in (Rayleigh(), HenyeyGreenstein(0.8)) if with_rest else ():
        for tau in (1e-8, 1.0, 50.0):
            lay = Layers([tau * 0.3, tau * 0.7], [1.0, 1.0], phase=phase)
            s = solve(lay, mu0=0.02, view_mu=[0.02, 0.1, 0.5, 1.0], view_dphi_deg=[0.0, 180.0],
                      nstr=16)
            dtypes.add(str(s.toa_up_I.dtype))
            ok = all(np.all(np.isfinite(np.asarray(getattr(s, k)))) for k in KEYS)
            r_t = (float(s.toa_up) + float(s.boa_direct_down) + float(s.boa_diffuse_down)) / 0.02
            hard.append({"tau": tau, "finite": bool(ok), "energy": abs(r_t - 1.0)})

    grads = jax.grad(grad_loss, argnums=(0, 1, 2, 3))(*grad_args()) if with_rest else ()
    grad_finite = all(bool(np.all(np.isfinite(np.asarray(g)))) for g in grads)
    print(json.dumps({"dtypes": sorted(dtypes), "worst": worst, "where": where,
                      "nonfinite": nonfinite, "hard": hard, "grad_finite": grad_finite,
                      "grads": [np.asarray(g, float).tolist() for g in grads]}))


if __name__ == "__main__":
    jax.config.update("jax_enable_x64", False)
    main(sys.argv[1], with_cases="--no-cases" not in sys.argv[2:],
         with_rest="--cases-only" not in sys.argv[2:])
