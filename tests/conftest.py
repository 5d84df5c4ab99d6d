"""Test configuration: float64 unless JAX_ENABLE_X64=0 (the float32 leg)."""

import os

import jax

X64 = os.environ.get("JAX_ENABLE_X64", "1") not in ("0", "false", "False")
jax.config.update("jax_enable_x64", X64)
jax.config.update("jax_numpy_rank_promotion", "raise")
