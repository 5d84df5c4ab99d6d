"""Lights. Each gives, for a shading point, a direction toward it, the radiance it delivers
through that direction per unit solid angle of the sampled direction (i.e. already divided by
the sampling pdf), and the distance to it (for the shadow ray)."""

from __future__ import annotations

import abc

import equinox as eqx
import jax
import jax.numpy as jnp

from ._checks import as_float_array, check_nonnegative
from ._checks import as_vec3 as _vec3


def _spectrum(name, v):
    return check_nonnegative(name, as_float_array(name, v, ndim=(0, 1)))


class AbstractLight(eqx.Module):
    is_delta = True  # point and directional lights are reached only by next-event estimation

    @abc.abstractmethod
    def sample(self, x, key):
        """``(wi, L_over_pdf, distance)`` for shading point ``x``."""


class PointLight(AbstractLight):
    """Isotropic point source (a central star): ``intensity`` [W sr^-1 nm^-1] per wavelength."""

    position: jnp.ndarray
    intensity: jnp.ndarray

    def __init__(self, position, intensity):
        self.position = _vec3("PointLight.position", position)
        self.intensity = jnp.atleast_1d(_spectrum("PointLight.intensity", intensity))

    def sample(self, x, key=None):
        v = self.position - x
        r2 = jnp.dot(v, v)
        ok = r2 > 0
        r = jnp.sqrt(jnp.where(ok, r2, 1.0))
        wi = v / r
        return wi, jnp.where(ok, self.intensity / jnp.where(ok, r2, 1.0), 0.0), r


class DirectionalLight(AbstractLight):
    """Distant sun: ``irradiance`` [W m^-2 nm^-1] on a surface normal to the beam; ``to_sun`` is
    the unit direction from the scene toward the sun."""

    to_sun: jnp.ndarray
    irradiance: jnp.ndarray

    def __init__(self, to_sun, irradiance):
        d = _vec3("DirectionalLight.to_sun", to_sun)
        n = jnp.linalg.norm(d)
        if float(n) == 0.0:
            raise ValueError("DirectionalLight.to_sun must be a non-zero vector.")
        self.to_sun = d / n
        self.irradiance = jnp.atleast_1d(_spectrum("DirectionalLight.irradiance", irradiance))

    def sample(self, x, key=None):
        return self.to_sun, self.irradiance, jnp.asarray(jnp.inf, x.dtype)


class EnvironmentLight(AbstractLight):
    """Constant radiance ``radiance`` [W m^-2 sr^-1 nm^-1] from every direction at infinity.
    Reached by paths that escape (and sampled uniformly over the sphere by single scattering)."""

    radiance: jnp.ndarray
    is_delta = False

    def __init__(self, radiance):
        self.radiance = jnp.atleast_1d(_spectrum("EnvironmentLight.radiance", radiance))

    def sample(self, x, key):
        k1, k2 = jax.random.split(key)
        z = 2.0 * jax.random.uniform(k1, dtype=x.dtype) - 1.0
        phi = 2.0 * jnp.pi * jax.random.uniform(k2, dtype=x.dtype)
        s = jnp.sqrt(jnp.clip(1 - z * z, 0, 1))
        wi = jnp.stack([s * jnp.cos(phi), s * jnp.sin(phi), z])
        return wi, self.radiance * (4.0 * jnp.pi), jnp.asarray(jnp.inf, x.dtype)
