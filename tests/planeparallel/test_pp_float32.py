"""The solver in float32 (in a subprocess with JAX_ENABLE_X64=0): finite everywhere and within
float32's reach of float64 and DISORT.

It used to return NaN in float32 for every conservative layer: the ssa guard 1 - 1e-8 rounds to
1 there, so k = 0 and the delta block of the boundary system is singular. float32 now uses a
guard of 1e-5 (``_solver.SSA_GUARD_F32``). Measured (2026-12-18): the 69 reference cases at
nstr 32 within 1.1e-3 of DISORT at nstr 128 (the float64 solver: 1e-6; the rest is float32
rounding, largest where TMS subtracts two close single-scattering terms); R + T = 1 within 5e-4
for ssa = 1 at tau 50 (the guard's absorption) and 8e-5 at tau 1e-8; gradients within 3e-3 of
float64 (largest for the ssa = 1 layer and g). The bounds below are about twice those.

d/d ssa of the ssa = 1 layer is rounding-limited, and no float32 bound tighter than its
rounding can hold for it: in float32 that layer's 1 - w' is the guard, 1e-5, held to a relative
float32 eps / 1e-5 = 1.2e-2, and the small eigenvalue k^2 ~ 3 (1 - w') comes out of matrix
entries of order 1 with an absolute error of order eps, i.e. a relative one of order
eps / 1e-5 again. Equally valid evaluation orders of the same formulas moved that one derivative
between 3e-3 and 8.7e-3 of float64: forming V^-1 by another product order (the same matrix)
gave 8.7e-3 (2026-12-20); XLA's loop emitters (``--xla_cpu_use_fusion_emitters=false``, which
tests/conftest.py sets) give 7.2e-3 (2026-12-21). That derivative is therefore held to
2 eps / SSA_GUARD_F32 (2.4e-2), the others to 7e-3 (measured: 4e-5 to 3e-3). float32 keeps
the solver's former eigen path (``_solver._mode_eigen``); float64 takes
``_solver._eig_pair``, whose gradients agree with the former path to ~1e-15
(test_pp_eig_jvp.py).
"""

import json
import os
import pathlib
import subprocess
import sys

import jax
import numpy as np
import pytest
from _pp_common import DATA

HERE = pathlib.Path(__file__).resolve().parent


def _run(*flags):
    env = dict(os.environ, JAX_ENABLE_X64="0")
    r = subprocess.run([sys.executable, str(HERE / "_float32_check.py"), str(DATA / "cases.json"),
                        *flags], capture_output=True, text=True, timeout=900, env=env)
    assert r.returncode == 0, r.stderr[-3000:]
    return json.loads(r.stdout.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def f32():
    """The hard cases and the gradient (the 69 reference cases: the slow test below)."""
    return _run("--no-cases")


@pytest.mark.slow  # 70-140 s (compilations): keeps the default run under 15 min (README)
def test_float32_reference_cases_finite_and_close():
    f = _run("--cases-only")
    assert f["dtypes"] == ["float32"]
    assert f["nonfinite"] == []
    assert f["worst"] < 2.5e-3, f["where"]


def test_float32_hard_cases(f32):
    assert f32["dtypes"] == ["float32"]
    assert len(f32["hard"]) == 6
    for h in f32["hard"]:
        assert h["finite"], h
        assert h["energy"] < 1e-3, h


@pytest.mark.skipif(not jax.config.jax_enable_x64, reason="compares with float64")
def test_float32_gradients_match_float64(f32):
    from _float32_check import grad_args, grad_loss

    from pmastro.planeparallel._solver import SSA_GUARD_F32

    args = grad_args()
    ref = jax.grad(grad_loss, argnums=(0, 1, 2, 3))(*args)
    assert f32["grad_finite"]
    conservative = np.asarray(args[1]) == 1.0  # the ssa = 1 layer (grad_args: ssa 0.9, 1.0)
    assert conservative.sum() == 1
    for i, (got, want) in enumerate(zip(f32["grads"], ref, strict=True)):
        got, want = np.asarray(got), np.asarray(want)
        if i == 1:  # d/d ssa: the conservative layer's entry is rounding-limited (docstring)
            bound = 2.0 * float(np.finfo(np.float32).eps) / SSA_GUARD_F32
            np.testing.assert_allclose(got[conservative], want[conservative], rtol=bound)
            got, want = got[~conservative], want[~conservative]
        np.testing.assert_allclose(got, want, rtol=7e-3)
