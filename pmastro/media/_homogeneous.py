from __future__ import annotations

import jax.numpy as jnp

from .._checks import check_bounds
from ..optics import Species
from ._base import AbstractDensityMedium, inside_box
from ._species import species_tuple


class Homogeneous(AbstractDensityMedium):
    """Constant coefficients inside ``bounds`` (everywhere if ``bounds`` is None).

    ``Homogeneous(sigma_t=..., albedo=..., phase=...)`` or ``Homogeneous(species=...)`` with unit
    density. Optical depth is closed form (Beer-Lambert).
    """

    species: tuple[Species, ...]
    box: jnp.ndarray

    has_exact_optical_depth = True

    def __init__(self, sigma_t=None, albedo=None, phase=None, *, emission=None, species=None,
                 bounds=None):
        self.species = species_tuple("Homogeneous", species, sigma_t, albedo, phase, emission)
        if bounds is None:
            self.box = jnp.array([[-jnp.inf] * 3, [jnp.inf] * 3])
        else:
            self.box = check_bounds("Homogeneous.bounds", bounds)

    @property
    def bounds(self):
        return self.box

    def densities(self, x):
        inside = inside_box(x, self.box)
        return jnp.where(inside, 1.0, 0.0).astype(x.dtype) * jnp.ones((len(self.species),),
                                                                      x.dtype)

    def density_range(self, origin, direction, t0, t1):
        one = jnp.ones((len(self.species),), origin.dtype)
        return one, one

    def optical_depth(self, origin, direction, t0, t1):
        t0c, t1c = self.segment(origin, direction, t1)
        length = jnp.clip(t1c - jnp.maximum(t0, t0c), 0.0, None)
        return self._coefficients(jnp.ones((len(self.species),), origin.dtype)) * length
