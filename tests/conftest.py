"""Test configuration: float64 unless JAX_ENABLE_X64=0 (the float32 leg)."""

import os

import jax

X64 = os.environ.get("JAX_ENABLE_X64", "1") not in ("0", "false", "False")
jax.config.update("jax_enable_x64", X64)
jax.config.update("jax_numpy_rank_promotion", "raise")

# One persistent compilation cache per test run, shared by its pytest-xdist workers (they set
# PYTEST_XDIST_TESTRUNUID alike): most of the suite's time is XLA compilation, and tests in
# different files, or jitted closures rebuilt per test, compile identical programs. A fresh run
# starts from an empty cache, so every program is compiled at least once per run.
_RUN = os.environ.get("PYTEST_XDIST_TESTRUNUID") or f"single-{os.getpid()}"
_CACHE = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                      ".pytest-jax-cache", _RUN)
jax.config.update("jax_compilation_cache_dir", _CACHE)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
