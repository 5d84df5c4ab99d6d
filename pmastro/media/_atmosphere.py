from __future__ import annotations

import jax.numpy as jnp

from .._checks import as_float_array, check_finite, check_nonnegative, check_positive
from ..geometry import intersect_slab, intersect_sphere
from ..optics import Species
from ._base import AbstractDensityMedium
from ._radial import radius_range, safe_norm


def _species_seq(owner, species):
    if isinstance(species, Species):
        species = (species,)
    species = tuple(species)
    if not species or not all(isinstance(s, Species) for s in species):
        raise TypeError(f"{owner}.species must be a Species or a non-empty sequence of them.")
    return species


class ExponentialAtmosphere(AbstractDensityMedium):
    """Spherical atmosphere: species ``k`` has density ``n_k exp(-h / H_k)`` at altitude ``h``.

    Between the ground sphere (``planet_radius``) and the top of the atmosphere
    (``planet_radius + top_altitude``) around ``center``; zero elsewhere. Lengths in metres,
    ``surface_densities`` in the species' density unit (e.g. molecules m^-3).
    A ray's medium segment ends where it hits the ground (the planet is opaque).
    """

    species: tuple[Species, ...]
    surface_densities: jnp.ndarray
    scale_heights: jnp.ndarray
    planet_radius: jnp.ndarray
    top_altitude: jnp.ndarray
    center: jnp.ndarray

    def __init__(self, species, surface_densities, scale_heights, *, planet_radius=6.371e6,
                 top_altitude=1.0e5, center=(0.0, 0.0, 0.0)):
        self.species = _species_seq("ExponentialAtmosphere", species)
        n = len(self.species)
        sd = as_float_array("ExponentialAtmosphere.surface_densities", surface_densities,
                            ndim=(0, 1))
        self.surface_densities = check_nonnegative(
            "ExponentialAtmosphere.surface_densities", jnp.broadcast_to(sd, (n,)))
        sh = as_float_array("ExponentialAtmosphere.scale_heights", scale_heights, ndim=(0, 1))
        self.scale_heights = check_positive(
            "ExponentialAtmosphere.scale_heights", jnp.broadcast_to(sh, (n,)))
        self.planet_radius = check_positive(
            "ExponentialAtmosphere.planet_radius",
            as_float_array("ExponentialAtmosphere.planet_radius", planet_radius, ndim=0))
        self.top_altitude = check_positive(
            "ExponentialAtmosphere.top_altitude",
            as_float_array("ExponentialAtmosphere.top_altitude", top_altitude, ndim=0))
        c = as_float_array("ExponentialAtmosphere.center", center, ndim=1)
        if c.shape != (3,):
            raise ValueError(f"ExponentialAtmosphere.center must have 3 components, got {c.shape}.")
        self.center = check_finite("ExponentialAtmosphere.center", c)

    @property
    def top_radius(self):
        return self.planet_radius + self.top_altitude

    @property
    def bounds(self):
        r = self.top_radius
        return jnp.stack([self.center - r, self.center + r])

    def segment(self, origin, direction, t_max):
        t0, t1 = intersect_sphere(origin, direction, self.center, self.top_radius)
        g0, g1 = intersect_sphere(origin, direction, self.center, self.planet_radius)
        # a ray that does not approach the centre never reaches the ground: this keeps a ray
        # leaving a point on the ground (within rounding: 0.5 m in float32 on Earth) whole
        descends = jnp.dot(origin - self.center, direction) < 0
        hits_ground = (g1 > g0) & descends
        t1 = jnp.where(hits_ground & (g0 >= t0), jnp.minimum(t1, g0), t1)
        t1 = jnp.minimum(t1, t_max)
        return jnp.minimum(t0, t1), t1

    def altitude(self, x):
        return safe_norm(x - self.center) - self.planet_radius

    def densities(self, x):
        h = self.altitude(x)
        tol = 1e-6 * self.planet_radius  # points that ray rounding puts just past a boundary
        inside = (h >= -tol) & (h <= self.top_altitude + tol)
        d = self.surface_densities * jnp.exp(-jnp.clip(h, 0.0, None) / self.scale_heights)
        return jnp.where(inside, d, 0.0)

    def piece_length(self):
        return jnp.max(self.scale_heights)

    def density_range(self, origin, direction, t0, t1):
        rmin, rmax = radius_range(origin - self.center, direction, t0, t1)
        hmin = jnp.clip(rmin - self.planet_radius, 0.0, None)
        hmax = jnp.clip(rmax - self.planet_radius, 0.0, self.top_altitude)
        dmax = self.surface_densities * jnp.exp(-hmin / self.scale_heights)
        dmin = self.surface_densities * jnp.exp(-hmax / self.scale_heights)
        return dmax, dmin


class LayeredAtmosphere(AbstractDensityMedium):
    """Plane-parallel atmosphere of homogeneous layers stacked along +z.

    ``z_edges`` (n_layers + 1, increasing) are the layer boundaries [m]; ``densities``
    (n_layers, n_species) the constant density of each species in each layer. Infinite in x and
    y. Optical depth is closed form (sum over layers of coefficient x path length).
    """

    species: tuple[Species, ...]
    z_edges: jnp.ndarray
    layer_densities: jnp.ndarray

    has_exact_optical_depth = True

    def __init__(self, species, z_edges, densities):
        self.species = _species_seq("LayeredAtmosphere", species)
        z = check_finite("LayeredAtmosphere.z_edges",
                         as_float_array("LayeredAtmosphere.z_edges", z_edges, ndim=1))
        if z.shape[0] < 2:
            raise ValueError("LayeredAtmosphere.z_edges needs at least 2 edges (one layer).")
        dz = jnp.diff(z)
        if not isinstance(dz, jnp.ndarray) or bool(jnp.any(dz <= 0)):
            raise ValueError(
                f"LayeredAtmosphere.z_edges must be strictly increasing, got {z.tolist()}."
            )
        d = as_float_array("LayeredAtmosphere.densities", densities, ndim=(1, 2))
        if d.ndim == 1:
            d = d[:, None]
        if d.shape != (z.shape[0] - 1, len(self.species)):
            raise ValueError(
                f"LayeredAtmosphere.densities must have shape (n_layers, n_species) = "
                f"({z.shape[0] - 1}, {len(self.species)}), got {tuple(d.shape)}."
            )
        self.z_edges = z
        self.layer_densities = check_nonnegative("LayeredAtmosphere.densities", d)

    @property
    def bounds(self):
        inf = jnp.inf
        return jnp.array([[-inf, -inf, self.z_edges[0]], [inf, inf, self.z_edges[-1]]])

    def segment(self, origin, direction, t_max):
        t0, t1 = intersect_slab(origin, direction, self.z_edges[0], self.z_edges[-1])
        t1 = jnp.minimum(t1, t_max)
        return jnp.minimum(t0, t1), t1

    def _layer(self, z):
        i = jnp.searchsorted(self.z_edges, z, side="right") - 1
        return jnp.clip(i, 0, self.layer_densities.shape[0] - 1)

    def densities(self, x):
        z = x[2]
        inside = (z >= self.z_edges[0]) & (z <= self.z_edges[-1])
        return jnp.where(inside, self.layer_densities[self._layer(z)], 0.0)

    def density_range(self, origin, direction, t0, t1):
        za = origin[2] + t0 * direction[2]
        zb = origin[2] + t1 * direction[2]
        lo, hi = jnp.minimum(za, zb), jnp.maximum(za, zb)
        touched = (self.z_edges[1:] >= lo) & (self.z_edges[:-1] <= hi)
        d = self.layer_densities
        dmax = jnp.max(jnp.where(touched[:, None], d, 0.0), axis=0)
        dmin = jnp.min(jnp.where(touched[:, None], d, jnp.inf), axis=0)
        return dmax, jnp.where(jnp.isfinite(dmin), dmin, 0.0)

    def optical_depth(self, origin, direction, t0, t1):
        s0, s1 = self.segment(origin, direction, t1)
        a, b = jnp.maximum(t0, s0), s1
        dz = direction[2]
        za = origin[2] + a * dz
        zb = origin[2] + b * dz
        lo, hi = jnp.minimum(za, zb), jnp.maximum(za, zb)
        overlap = jnp.clip(jnp.minimum(hi, self.z_edges[1:]) - jnp.maximum(lo, self.z_edges[:-1]),
                           0.0, None)
        vertical = jnp.abs(dz) > 1e-12
        # path length in layer = vertical overlap / |cos| (or the whole length if horizontal)
        inv = 1.0 / jnp.where(vertical, jnp.abs(dz), 1.0)
        lengths = jnp.where(vertical, overlap * inv,
                            jnp.where(jnp.arange(overlap.shape[0]) == self._layer(za),
                                      jnp.clip(b - a, 0.0, None), 0.0))
        col = jnp.sum(lengths[:, None] * self.layer_densities, axis=0)
        return jnp.where(b > a, self._coefficients(col), 0.0)
