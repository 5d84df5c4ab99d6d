"""Opaque Lambertian surfaces (ground plane, planet sphere) with an albedo or an albedo map."""

from __future__ import annotations

import abc

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from ._checks import as_float_array, check_closed_range, check_positive
from ._checks import as_vec3 as _vec3
from .geometry import intersect_sphere, orthonormal_basis


def _albedo(owner, albedo):
    a = as_float_array(f"{owner}.albedo", albedo, ndim=(0, 1, 2, 3))
    return check_closed_range(f"{owner}.albedo", a, 0.0, 1.0)


class AbstractSurface(eqx.Module):
    @abc.abstractmethod
    def intersect(self, origin, direction):
        """Distance to the first forward hit (``inf`` if none)."""

    @abc.abstractmethod
    def normal(self, x): ...

    @abc.abstractmethod
    def albedo_at(self, x):
        """Lambertian albedo per wavelength at a surface point."""


class LambertianPlane(AbstractSurface):
    """Plane through ``point`` with unit ``normal`` (facing the side light comes from).

    ``albedo``: a spectrum (n_wl,) or scalar, or a map ``[rows, cols]`` / ``[rows, cols, n_wl]``
    covering the square of side ``map_extent`` centred on ``point`` (row 0 toward the plane's
    +v tangent, like an image seen from above), clamped outside.
    """

    point: jnp.ndarray
    n: jnp.ndarray
    albedo: jnp.ndarray
    map_extent: jnp.ndarray
    is_map: bool = eqx.field(static=True)

    def __init__(self, point=(0.0, 0.0, 0.0), normal=(0.0, 0.0, 1.0), albedo=0.3, *,
                 map_extent=1.0):
        self.point = _vec3("LambertianPlane.point", point)
        nn = np.asarray(_vec3("LambertianPlane.normal", normal), float)
        if np.linalg.norm(nn) == 0:
            raise ValueError("LambertianPlane.normal must be non-zero.")
        self.n = jnp.asarray(nn / np.linalg.norm(nn))
        a = _albedo("LambertianPlane", albedo)
        self.is_map = a.ndim >= 2
        if self.is_map and a.ndim == 2:
            a = a[..., None]
        self.albedo = a
        self.map_extent = check_positive("LambertianPlane.map_extent",
                                         as_float_array("LambertianPlane.map_extent",
                                                        map_extent, ndim=0))

    def intersect(self, origin, direction):
        den = jnp.dot(direction, self.n)
        ok = jnp.abs(den) > 1e-12
        t = jnp.dot(self.point - origin, self.n) / jnp.where(ok, den, 1.0)
        return jnp.where(ok & (t > 0), t, jnp.inf)

    def normal(self, x):
        return self.n

    def albedo_at(self, x):
        if not self.is_map:
            return jnp.atleast_1d(self.albedo)
        s, t = orthonormal_basis(self.n)
        rel = x - self.point
        rows, cols = self.albedo.shape[0], self.albedo.shape[1]
        u = (jnp.dot(rel, s) / self.map_extent + 0.5) * cols
        v = (0.5 - jnp.dot(rel, t) / self.map_extent) * rows
        j = jnp.clip(jnp.floor(u).astype(jnp.int32), 0, cols - 1)
        i = jnp.clip(jnp.floor(v).astype(jnp.int32), 0, rows - 1)
        return self.albedo[i, j]


class LambertianSphere(AbstractSurface):
    """Opaque sphere (a planet); ``albedo`` a spectrum, or a map ``[lat rows, lon cols(, n_wl)]``
    in equirectangular latitude/longitude about +z (row 0 = north pole)."""

    center: jnp.ndarray
    radius: jnp.ndarray
    albedo: jnp.ndarray
    is_map: bool = eqx.field(static=True)

    def __init__(self, center=(0.0, 0.0, 0.0), radius=1.0, albedo=0.3):
        self.center = _vec3("LambertianSphere.center", center)
        self.radius = check_positive("LambertianSphere.radius",
                                     as_float_array("LambertianSphere.radius", radius, ndim=0))
        a = _albedo("LambertianSphere", albedo)
        self.is_map = a.ndim >= 2
        if self.is_map and a.ndim == 2:
            a = a[..., None]
        self.albedo = a

    def intersect(self, origin, direction):
        t0, t1 = intersect_sphere(origin, direction, self.center, self.radius)
        hit = t1 > t0
        outside = jnp.sum((origin - self.center) ** 2) > self.radius**2
        return jnp.where(hit & outside & (t0 > 0), t0, jnp.inf)

    def normal(self, x):
        v = x - self.center
        return v / jnp.linalg.norm(v)

    def albedo_at(self, x):
        if not self.is_map:
            return jnp.atleast_1d(self.albedo)
        v = self.normal(x)
        lat = jnp.arcsin(jnp.clip(v[2], -1, 1))
        lon = jnp.arctan2(v[1], v[0])
        rows, cols = self.albedo.shape[0], self.albedo.shape[1]
        i = jnp.clip(((0.5 - lat / jnp.pi) * rows).astype(jnp.int32), 0, rows - 1)
        j = jnp.clip(((lon / (2 * jnp.pi) + 0.5) * cols).astype(jnp.int32), 0, cols - 1)
        return self.albedo[i, j]
