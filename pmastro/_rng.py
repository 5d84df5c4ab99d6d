"""Counter-based uniforms for tracking loops.

jax.random's threefry costs 3-6x the whole tracking step on CPU (measured in
shared/reference/jax/README.md, section 4.4), so inside loops pmastro draws uniforms from an
integer hash of (per-path seed, counter). The per-path seed comes from an explicit jax.random
key: same key, same result. The hash is the PCG output permutation as a hash function
(Jarzynski & Olano 2020, "Hash functions for GPU rendering", JCGT 9(3)), applied twice.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def _pcg(v):
    v = v * jnp.uint32(747796405) + jnp.uint32(2891336453)
    w = ((v >> ((v >> jnp.uint32(28)) + jnp.uint32(4))) ^ v) * jnp.uint32(277803737)
    return (w >> jnp.uint32(22)) ^ w


def seed_from_key(key):
    """A 32-bit seed for one path, from a jax.random key (typed or raw)."""
    return jax.random.bits(key, (), jnp.uint32)


def uniform(seed, counter, dtype):
    """Uniform in (0, 1] from (seed, counter) (counter: uint32 array or int).

    float32: 24 random bits; float64: 53 bits from two hashes. The value is never 0, so
    ``-log(u)`` is finite: free flights are truncated at 16.6 (float32) or 36.7 (float64)
    mean free paths, a probability of 6e-8 and 1e-16 respectively.
    """
    c = jnp.asarray(counter, jnp.uint32)
    h1 = _pcg(seed ^ _pcg(c * jnp.uint32(2)))
    if jnp.dtype(dtype) == jnp.float64:
        h2 = _pcg(seed ^ _pcg(c * jnp.uint32(2) + jnp.uint32(1)))
        hi = (h1 >> jnp.uint32(6)).astype(jnp.float64)  # 26 bits
        lo = (h2 >> jnp.uint32(5)).astype(jnp.float64)  # 27 bits
        return (hi * 134217728.0 + lo + 1.0) * (1.0 / 9007199254740992.0)
    return ((h1 >> jnp.uint32(8)).astype(jnp.float32) + 1.0) * jnp.float32(1.0 / 16777216.0)
