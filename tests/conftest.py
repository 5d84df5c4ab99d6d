"""Test configuration: float64 unless JAX_ENABLE_X64=0 (the float32 leg), and XLA:CPU's loop
emitters instead of its fusion emitters unless PMASTRO_TEST_XLA=stock.

Most of the suite's time is XLA compilation of distinct programs (a per-run persistent
compilation cache, tried ad hoc on four plane-parallel test files, had no hit: no program is
compiled twice in one process). ``--xla_cpu_use_fusion_emitters=false`` compiles the
plane-parallel solver's program in 0.54-0.59x the time, and the five slowest test files ran
1.56-1.58x faster with it (benchmarks/RESULTS_xla.md, ``benchmarks/scripts/xla_emitters.py``).
The flag only chooses how XLA turns the same HLO into machine code; results differ in the last
bits (summation order), which the tests' bounds must allow anyway. It must be in the
environment before JAX creates its CPU client, so it is set here, before any test runs, and is
inherited by the tests' subprocesses. ``PMASTRO_TEST_XLA=stock`` runs the suite with XLA's
default emitters (what a user's process gets unless it sets the flag itself).
"""

import os

import jax

X64 = os.environ.get("JAX_ENABLE_X64", "1") not in ("0", "false", "False")
jax.config.update("jax_enable_x64", X64)
jax.config.update("jax_numpy_rank_promotion", "raise")

if os.environ.get("PMASTRO_TEST_XLA", "legacy") != "stock":
    from pmastro.cli import use_loop_emitters  # (no JAX client exists yet: nothing has run)

    use_loop_emitters()


import numpy as np  # noqa: E402
import pytest  # noqa: E402


def rounding_rtol(f64: float = 1e-12, ulps32: int = 64) -> float:
    """The relative bound for two computations of the same value that differ only in rounding
    (summation order, fusion, batching): ``f64`` in float64, ``ulps32`` float32 epsilons in the
    float32 leg (7.6e-6 at 64: the largest difference seen there was 11 eps)."""
    return f64 if X64 else ulps32 * float(np.finfo(np.float32).eps)


@pytest.fixture(autouse=True)
def _restore_precision():
    """The CLIs switch float64 on for their jobs (``pmastro fit``, ``planeparallel``,
    ``dehaze``, ``render --x64``), process-wide; tests that call them in-process would leave
    every later test of their worker in float64, so the float32 leg would check less than it
    says. Each test starts (and ends) in the leg's precision."""
    jax.config.update("jax_enable_x64", X64)
    yield
    jax.config.update("jax_enable_x64", X64)
