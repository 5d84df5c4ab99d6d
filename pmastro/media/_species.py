"""Building the species tuple of a medium from either ``species=`` or coefficient keywords."""

from __future__ import annotations

from .._checks import as_float_array, check_closed_range, check_nonnegative
from ..optics import Species


def species_tuple(owner: str, species, sigma_t, albedo, phase, emission):
    """``species`` (one Species or a sequence) or the shorthand ``sigma_t``/``albedo``/``phase``
    (one species whose cross-section is ``sigma_t`` per unit density)."""
    if species is not None:
        if any(v is not None for v in (sigma_t, albedo, phase, emission)):
            raise TypeError(
                f"{owner}: give either species= or sigma_t=/albedo=/phase=/emission=, not both."
            )
        if isinstance(species, Species):
            return (species,)
        out = tuple(species)
        if not out or not all(isinstance(s, Species) for s in out):
            raise TypeError(f"{owner}.species must be a Species or a non-empty sequence of them.")
        return out
    if sigma_t is None:
        raise TypeError(f"{owner} needs species= or sigma_t=.")
    if (albedo is None) != (phase is None):
        raise TypeError(
            f"{owner}: a scattering medium needs both albedo= and phase= (got "
            f"albedo={albedo!r}, phase={phase!r}); a pure absorber needs neither."
        )
    # validated here so that the message names the user's field, not Species'
    sigma_t = check_nonnegative(f"{owner}.sigma_t", as_float_array(f"{owner}.sigma_t", sigma_t,
                                                                 ndim=(0, 1)))
    if albedo is not None:
        albedo = check_closed_range(
            f"{owner}.albedo", as_float_array(f"{owner}.albedo", albedo, ndim=(0, 1)), 0.0, 1.0
        )
    if emission is not None:
        emission = check_nonnegative(
            f"{owner}.emission", as_float_array(f"{owner}.emission", emission, ndim=(0, 1))
        )
    return (Species(cross_section=sigma_t, albedo=albedo, phase=phase, emission=emission),)
