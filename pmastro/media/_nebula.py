"""Analytic nebula density fields: spherical, ellipsoidal and bipolar (hourglass) shells."""

from __future__ import annotations

import jax.numpy as jnp

from .._checks import (
    as_float_array,
    check_bounds,
    check_nonnegative,
    check_positive,
)
from .._checks import as_vec3 as _vec3
from ..optics import Species
from ._base import AbstractDensityMedium, inside_box
from ._radial import gaussian_profile_range, radius_range, safe_norm
from ._species import species_tuple


def rotation_zyz(angles):
    """Rotation matrix R = Rz(alpha) Ry(beta) Rz(gamma) for Euler angles [rad] (body -> world)."""
    a, b, c = angles[0], angles[1], angles[2]

    def rz(t):
        ct, st = jnp.cos(t), jnp.sin(t)
        z, o = jnp.zeros_like(t), jnp.ones_like(t)
        return jnp.stack([jnp.stack([ct, -st, z]), jnp.stack([st, ct, z]), jnp.stack([z, z, o])])

    cb, sb = jnp.cos(b), jnp.sin(b)
    z, o = jnp.zeros_like(b), jnp.ones_like(b)
    ry = jnp.stack([jnp.stack([cb, z, sb]), jnp.stack([z, o, z]), jnp.stack([-sb, z, cb])])
    return rz(a) @ ry @ rz(c)




def _scalar_pos(name, v):
    return check_positive(name, as_float_array(name, v, ndim=0))


class SphericalShell(AbstractDensityMedium):
    """``n(x) = peak * exp(-(|x - center| - radius)^2 / (2 width^2))`` inside ``bounds``.

    ``width`` is the Gaussian sigma of the radial profile [m] (FWHM = 2.3548 width). Default
    bounds: the centred cube of half-side ``radius + 6 width``.
    """

    species: tuple[Species, ...]
    center: jnp.ndarray
    radius: jnp.ndarray
    width: jnp.ndarray
    peak: jnp.ndarray
    box: jnp.ndarray

    def __init__(self, radius, width, peak=1.0, sigma_t=None, albedo=None, phase=None, *,
                 center=(0.0, 0.0, 0.0), emission=None, species=None, bounds=None):
        self.species = species_tuple("SphericalShell", species, sigma_t, albedo, phase, emission)
        self.center = _vec3("SphericalShell.center", center)
        self.radius = check_nonnegative(
            "SphericalShell.radius", as_float_array("SphericalShell.radius", radius, ndim=0))
        self.width = _scalar_pos("SphericalShell.width", width)
        self.peak = check_nonnegative(
            "SphericalShell.peak", as_float_array("SphericalShell.peak", peak, ndim=0))
        if bounds is None:
            h = self.radius + 6.0 * self.width
            bounds = jnp.stack([self.center - h, self.center + h])
        self.box = check_bounds("SphericalShell.bounds", bounds)

    @property
    def bounds(self):
        return self.box

    def densities(self, x):
        r = safe_norm(x - self.center)
        d = self.peak * jnp.exp(-0.5 * ((r - self.radius) / self.width) ** 2)
        inside = inside_box(x, self.box)
        return jnp.where(inside, d, 0.0) * jnp.ones((len(self.species),), x.dtype)

    def piece_length(self):
        return 2.0 * self.width

    def density_range(self, origin, direction, t0, t1):
        rmin, rmax = radius_range(origin - self.center, direction, t0, t1)
        hi, lo = gaussian_profile_range(rmin, rmax, self.radius, self.width)
        one = jnp.ones((len(self.species),), origin.dtype)
        return self.peak * hi * one, self.peak * lo * one


class EllipsoidalShell(AbstractDensityMedium):
    """Shell on an ellipsoid: ``n = peak * exp(-(rho - 1)^2 / (2 width^2))``.

    ``rho = |R^T (x - center) / semi_axes|`` is the ellipsoidal radius (1 on the shell's mid
    surface); ``width`` is dimensionless (relative thickness); ``orientation`` are ZYZ Euler
    angles [rad] rotating body axes to world axes.
    """

    species: tuple[Species, ...]
    center: jnp.ndarray
    semi_axes: jnp.ndarray
    orientation: jnp.ndarray
    width: jnp.ndarray
    peak: jnp.ndarray
    box: jnp.ndarray

    def __init__(self, semi_axes, width, peak=1.0, sigma_t=None, albedo=None, phase=None, *,
                 center=(0.0, 0.0, 0.0), orientation=(0.0, 0.0, 0.0), emission=None,
                 species=None, bounds=None):
        self.species = species_tuple("EllipsoidalShell", species, sigma_t, albedo, phase,
                                     emission)
        self.center = _vec3("EllipsoidalShell.center", center)
        self.semi_axes = check_positive("EllipsoidalShell.semi_axes",
                                        _vec3("EllipsoidalShell.semi_axes", semi_axes))
        self.orientation = _vec3("EllipsoidalShell.orientation", orientation)
        self.width = _scalar_pos("EllipsoidalShell.width", width)
        self.peak = check_nonnegative(
            "EllipsoidalShell.peak", as_float_array("EllipsoidalShell.peak", peak, ndim=0))
        if bounds is None:
            h = jnp.max(self.semi_axes) * (1.0 + 6.0 * self.width)
            bounds = jnp.stack([self.center - h, self.center + h])
        self.box = check_bounds("EllipsoidalShell.bounds", bounds)

    @property
    def bounds(self):
        return self.box

    def _to_unit(self, v):
        return (rotation_zyz(self.orientation).T @ v) / self.semi_axes

    def densities(self, x):
        rho = safe_norm(self._to_unit(x - self.center))
        d = self.peak * jnp.exp(-0.5 * ((rho - 1.0) / self.width) ** 2)
        inside = inside_box(x, self.box)
        return jnp.where(inside, d, 0.0) * jnp.ones((len(self.species),), x.dtype)

    def piece_length(self):
        return 2.0 * self.width * jnp.min(self.semi_axes)

    def density_range(self, origin, direction, t0, t1):
        p = self._to_unit(origin - self.center)
        v = self._to_unit(direction)
        rmin, rmax = radius_range(p, v, t0, t1)
        hi, lo = gaussian_profile_range(rmin, rmax, 1.0, self.width)
        one = jnp.ones((len(self.species),), origin.dtype)
        return self.peak * hi * one, self.peak * lo * one


class BipolarNebula(AbstractDensityMedium):
    """Hourglass: a shell whose radius grows from a waist to two polar lobes.

    In body coordinates (axis = body z after the ZYZ ``orientation``), with ``cos = z/r``:
    ``R(theta) = waist_radius + (lobe_radius - waist_radius) |cos theta|^sharpness`` and
    ``n = peak * exp(-(r - R(theta))^2 / (2 width^2))``.
    """

    species: tuple[Species, ...]
    center: jnp.ndarray
    waist_radius: jnp.ndarray
    lobe_radius: jnp.ndarray
    sharpness: jnp.ndarray
    width: jnp.ndarray
    peak: jnp.ndarray
    orientation: jnp.ndarray
    box: jnp.ndarray

    def __init__(self, waist_radius, lobe_radius, width, peak=1.0, sigma_t=None, albedo=None,
                 phase=None, *, sharpness=2.0, center=(0.0, 0.0, 0.0),
                 orientation=(0.0, 0.0, 0.0), emission=None, species=None, bounds=None):
        self.species = species_tuple("BipolarNebula", species, sigma_t, albedo, phase, emission)
        self.center = _vec3("BipolarNebula.center", center)
        self.waist_radius = _scalar_pos("BipolarNebula.waist_radius", waist_radius)
        self.lobe_radius = _scalar_pos("BipolarNebula.lobe_radius", lobe_radius)
        if not isinstance(self.lobe_radius, jnp.ndarray) or bool(
            self.lobe_radius < self.waist_radius
        ):
            raise ValueError(
                f"BipolarNebula.lobe_radius={float(self.lobe_radius)} must be >= waist_radius="
                f"{float(self.waist_radius)}."
            )
        self.sharpness = _scalar_pos("BipolarNebula.sharpness", sharpness)
        self.width = _scalar_pos("BipolarNebula.width", width)
        self.peak = check_nonnegative(
            "BipolarNebula.peak", as_float_array("BipolarNebula.peak", peak, ndim=0))
        self.orientation = _vec3("BipolarNebula.orientation", orientation)
        if bounds is None:
            h = self.lobe_radius + 6.0 * self.width
            bounds = jnp.stack([self.center - h, self.center + h])
        self.box = check_bounds("BipolarNebula.bounds", bounds)

    @property
    def bounds(self):
        return self.box

    def densities(self, x):
        xb = rotation_zyz(self.orientation).T @ (x - self.center)
        r = safe_norm(xb)
        cos = jnp.where(r > 0, xb[2] / jnp.where(r > 0, r, 1.0), 0.0)
        # |cos|^k with a finite gradient at cos = 0
        ac = jnp.abs(cos)
        pw = jnp.where(ac > 0, jnp.where(ac > 0, ac, 1.0) ** self.sharpness, 0.0)
        big_r = self.waist_radius + (self.lobe_radius - self.waist_radius) * pw
        d = self.peak * jnp.exp(-0.5 * ((r - big_r) / self.width) ** 2)
        inside = inside_box(x, self.box)
        return jnp.where(inside, d, 0.0) * jnp.ones((len(self.species),), x.dtype)

    def piece_length(self):
        return 2.0 * self.width

    def density_range(self, origin, direction, t0, t1):
        rmin, rmax = radius_range(origin - self.center, direction, t0, t1)
        # R(theta) lies in [waist, lobe]: the distance of [rmin, rmax] to that interval bounds
        # |r - R(theta)| from below.
        gap = jnp.maximum(jnp.maximum(self.waist_radius - rmax, rmin - self.lobe_radius), 0.0)
        hi = jnp.exp(-0.5 * (gap / self.width) ** 2)
        one = jnp.ones((len(self.species),), origin.dtype)
        return self.peak * hi * one, jnp.zeros_like(one)
