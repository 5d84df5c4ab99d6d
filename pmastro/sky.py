"""Spherical-atmosphere scenes: the Earth's Rayleigh + aerosol atmosphere over an opaque
planet, lit by the sun, for sky domes (fisheye from the ground), sunsets and views from orbit.

Single scattering is computed exactly along each view ray by :class:`SingleScattering` with
``sampling="adaptive"`` (nodes follow the optical depth) and Gauss-Legendre shadow rays to the
sun (smooth integrands); the planet occludes the sun below the horizon. Multiple scattering:
the spectral :class:`PathTracer` in the spherical shell (unbiased; its error is its noise, from
independent passes).
"""

from __future__ import annotations

import numpy as np

from . import optics
from .lights import DirectionalLight
from .media import ExponentialAtmosphere
from .phase import HenyeyGreenstein
from .surfaces import LambertianSphere

EARTH_RADIUS = 6.371e6  # m


def sun_direction(zenith_deg: float, azimuth_deg: float = 0.0):
    """Unit vector toward the sun for an observer at the north pole of the planet frame
    (local zenith = +z; azimuth from +y (north) toward +x (east))."""
    z = np.radians(zenith_deg)
    a = np.radians(azimuth_deg)
    return np.array([np.sin(z) * np.sin(a), np.sin(z) * np.cos(a), np.cos(z)])


def earth_atmosphere(wavelengths_nm, *, pressure_hpa=1013.25, aod_550=0.1, angstrom=1.3,
                     aerosol_ssa=0.95, aerosol_g=0.7, aerosol_scale_height=1200.0,
                     rayleigh_scale_height=8000.0, top_altitude=100e3,
                     planet_radius=EARTH_RADIUS):
    """Exponential Rayleigh (Bodhaine et al. 1999 cross-sections, column from the surface
    pressure) + aerosol (Angstrom law, HG phase) atmosphere around a planet centred at the
    origin. Returns the medium."""
    wl = np.atleast_1d(np.asarray(wavelengths_nm, float))
    air = optics.Species.rayleigh_air(wl)
    column = float(optics.air_column_number(pressure_hpa))  # molecules m^-2
    n0 = column / rayleigh_scale_height / (1 - np.exp(-top_altitude / rayleigh_scale_height))
    tau_a = np.asarray(optics.angstrom_optical_depth(wl, aod_550, angstrom))
    ext = tau_a / aerosol_scale_height / (1 - np.exp(-top_altitude / aerosol_scale_height))
    aer = optics.Species(ext, albedo=aerosol_ssa, phase=HenyeyGreenstein(aerosol_g))
    return ExponentialAtmosphere((air, aer), [n0, 1.0],
                                 [rayleigh_scale_height, aerosol_scale_height],
                                 planet_radius=planet_radius, top_altitude=top_altitude)


def planet(albedo=0.1, radius=EARTH_RADIUS):
    return LambertianSphere((0.0, 0.0, 0.0), radius, albedo)


def sun(wavelengths_nm, zenith_deg, azimuth_deg=0.0, *, irradiance=None):
    from .spectrum import solar_irradiance

    irr = solar_irradiance(wavelengths_nm) if irradiance is None else irradiance
    return DirectionalLight(sun_direction(zenith_deg, azimuth_deg), irr)
