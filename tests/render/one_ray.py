"""Samples of one integrator along one ray through the unit box, and the deterministic
single-scattering value of that ray (tests/render/test_ssmc.py, test_segment_nee.py)."""

import jax
import jax.numpy as jnp
import numpy as np
from conftest import X64

from pmastro.integrators import SingleScattering

# one ray, off every axis, through the box
O = np.array([0.05, 0.02, 4.0])
D = np.array([0.01, -0.02, -1.0]) / np.linalg.norm([0.01, -0.02, -1.0])


def samples(scene, integ, n, seed=1, d=D):
    dt = jnp.float64 if X64 else jnp.float32
    o, d = jnp.asarray(O, dt), jnp.asarray(d, dt)
    f = jax.jit(jax.vmap(lambda k: integ.radiance(scene, o, d, k, None)))
    return np.asarray(f(jax.random.split(jax.random.key(seed), n)), np.float64)[:, 0]


def deterministic(scene, n=4096, d=D, **kw):
    dt = jnp.float64 if X64 else jnp.float32
    integ = SingleScattering(n, **kw)
    return float(integ.radiance(scene, jnp.asarray(O, dt), jnp.asarray(d, dt), None,
                                integ.prepare(scene))[0])
