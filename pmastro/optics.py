"""Optical properties of the scatterers: Rayleigh scattering by air, Angstrom aerosols, species.

Rayleigh scattering of dry air follows Bodhaine, Wood, Dutton & Slusser (1999), "On Rayleigh
optical depth calculations", J. Atmos. Oceanic Technol. 16, 1854-1861 (equation numbers below
refer to that paper). Wavelengths are in nanometres at the interface; every output is SI
(cross-sections [m^2], columns [1/m^2], gravity [m/s^2]). All functions are plain ``jnp``,
differentiable, and broadcast over a 0-D or 1-D ``wavelength_nm`` (other arguments scalar, or
shaped so that they broadcast explicitly: rank promotion is not implicit in pmastro).
"""

from __future__ import annotations

from collections.abc import Sequence

import equinox as eqx
import jax.numpy as jnp

from ._checks import (
    as_float_array,
    check_closed_range,
    check_finite,
    check_nonnegative,
    check_positive,
    check_wavelengths,
)
from ._types import Spectrum
from .phase import AbstractPhaseFunction, Rayleigh, mix
from .phase._rayleigh import depolarization_from_king_factor

__all__ = [
    "refractive_index_air",
    "king_factor_air",
    "depolarization_air",
    "rayleigh_cross_section",
    "column_gravity",
    "air_column_number",
    "rayleigh_optical_depth",
    "angstrom_optical_depth",
    "angstrom_extinction",
    "Species",
    "mix_species",
]

AVOGADRO = 6.0221367e23  # [1/mol], the value used by Bodhaine et al. (1999)
N_S = 2.546899e25  # [1/m^3] molecular density of standard air (288.15 K, 1013.25 hPa)
# Volume mixing ratios of dry air [percent], Bodhaine et al. (1999) eq. 23 (CO2 added there).
_N2, _O2, _AR = 78.084, 20.946, 0.934


def _wavelength_um(wavelength_nm):
    return check_wavelengths("wavelength_nm", wavelength_nm) * 1e-3


def _co2(co2_ppm):
    c = as_float_array("co2_ppm", co2_ppm)
    return check_nonnegative("co2_ppm", c)


def _refractivity(lam_um, co2_ppm):
    """n - 1 of dry air at 288.15 K, 1013.25 hPa (eqs. 18 and 19)."""
    s2 = lam_um**-2
    n300 = 1e-8 * (8060.51 + 2480990.0 / (132.274 - s2) + 17455.7 / (39.32957 - s2))  # eq. 18
    return n300 * (1.0 + 0.54 * (co2_ppm * 1e-6 - 0.0003))  # eq. 19, C_CO2 in parts per volume


def _king_factor(lam_um, co2_ppm):
    s2 = lam_um**-2
    f_n2 = 1.034 + 3.17e-4 * s2  # eq. 5
    f_o2 = 1.096 + 1.385e-3 * s2 + 1.448e-4 * s2**2  # eq. 6
    f_ar, f_co2 = 1.00, 1.15  # constant King factors of Ar and CO2 used in eq. 23
    c = co2_ppm * 1e-4  # percent
    return (_N2 * f_n2 + _O2 * f_o2 + _AR * f_ar + c * f_co2) / (_N2 + _O2 + _AR + c)  # eq. 23


def refractive_index_air(wavelength_nm, co2_ppm=360.0):
    """Refractive index of dry air at 288.15 K and 1013.25 hPa.

    Peck & Reeder (1972) for 300 ppm CO2 (Bodhaine et al. 1999 eq. 18), scaled to ``co2_ppm``
    (eq. 19).
    """
    return 1.0 + _refractivity(_wavelength_um(wavelength_nm), _co2(co2_ppm))


def king_factor_air(wavelength_nm, co2_ppm=360.0):
    """King correction factor F(air) (dimensionless, ~1.049 at 550 nm).

    The mixing-ratio weighted mean (Bodhaine et al. 1999 eq. 23) of the King factors of N2
    (eq. 5), O2 (eq. 6), Ar (1.00) and CO2 (1.15).
    """
    return _king_factor(_wavelength_um(wavelength_nm), _co2(co2_ppm))


def depolarization_air(wavelength_nm, co2_ppm=360.0):
    """Depolarisation ratio of air, ``rho = 6 (F - 1) / (7 F + 3)`` from :func:`king_factor_air`.

    (Inverse of ``F = (6 + 3 rho) / (6 - 7 rho)``, the factor in eq. 2.)
    """
    return depolarization_from_king_factor(king_factor_air(wavelength_nm, co2_ppm))


def rayleigh_cross_section(wavelength_nm, co2_ppm=360.0):
    """Rayleigh scattering cross-section per molecule of dry air [m^2] (eq. 2).

    ``sigma = 24 pi^3 (n^2 - 1)^2 / (lambda^4 N_s^2 (n^2 + 2)^2) F(air)`` with ``n`` from
    eqs. 18-19, ``F`` from eq. 23 and ``N_s = 2.546899e19 cm^-3``. Evaluated as a square of
    ``(n^2 - 1) / ((n^2 + 2) N_s lambda^2)``, with ``n^2 - 1 = (n - 1)(n + 1)``, so that float32
    neither cancels nor overflows. (The product is independent of the temperature and pressure
    at which ``n`` and ``N_s`` are taken, as long as they are taken at the same state.)
    """
    lam = _wavelength_um(wavelength_nm)
    co2 = _co2(co2_ppm)
    nm1 = _refractivity(lam, co2)
    n2m1 = nm1 * (2.0 + nm1)
    ratio = n2m1 / ((3.0 + n2m1) * (N_S * 1e-12 * lam**2))  # [m]; N_s lambda^2 in 1/m
    return 24.0 * jnp.pi**3 * ratio**2 * _king_factor(lam, co2)


def column_gravity(latitude_deg=45.0, altitude_m=0.0):
    """Gravity representative of the air column above a site [m/s^2] (eqs. 10-11).

    Sea-level gravity at latitude phi (List 1968, eq. 10), then the height correction of eq. 11
    evaluated at the mass-weighted column altitude ``z_c = 0.73737 z + 5517.56`` [m]
    (z: site altitude in metres). Eqs. 10-11 are in cm s^-2 with z in metres; converted to SI.
    """
    lat = check_closed_range("latitude_deg", as_float_array("latitude_deg", latitude_deg),
                             -90.0, 90.0)
    z = check_finite("altitude_m", as_float_array("altitude_m", altitude_m))
    c2 = jnp.cos(2.0 * jnp.deg2rad(lat))
    g0 = 980.6160 * (1.0 - 0.0026373 * c2 + 0.0000059 * c2**2)  # eq. 10
    zc = 0.73737 * z + 5517.56
    g = (g0 - (3.085462e-4 + 2.27e-7 * c2) * zc + (7.254e-11 + 1.0e-13 * c2) * zc**2
         - (1.517e-17 + 6e-20 * c2) * zc**3)  # eq. 11
    return 1e-2 * g


def air_column_number(pressure_hpa=1013.25, latitude_deg=45.0, altitude_m=0.0, co2_ppm=360.0):
    """Molecules of dry air per unit area above the site [1/m^2]: ``P A / (m_a g)`` (eq. 4).

    ``m_a = 15.0556 C + 28.9595`` g/mol (C: CO2 in parts per volume) and ``g`` from
    :func:`column_gravity`.
    """
    p = check_positive("pressure_hpa", as_float_array("pressure_hpa", pressure_hpa))
    m_a = 1e-3 * (15.0556 * _co2(co2_ppm) * 1e-6 + 28.9595)  # [kg/mol]
    return (100.0 * p) * AVOGADRO / (m_a * column_gravity(latitude_deg, altitude_m))


def rayleigh_optical_depth(wavelength_nm, pressure_hpa=1013.25, latitude_deg=45.0,
                           altitude_m=0.0, co2_ppm=360.0):
    """Vertical Rayleigh optical depth of the atmosphere above a site, ``sigma P A / (m_a g)``.

    Eq. 4 with :func:`rayleigh_cross_section` (eq. 2) and :func:`air_column_number`. At
    1013.25 hPa, 45 deg, sea level and 360 ppm this gives 0.3602 at 400 nm, 0.09707 at 550 nm and
    0.03642 at 700 nm, within 1e-4 (relative) of the paper's fit, eq. 30.
    """
    sigma = rayleigh_cross_section(wavelength_nm, co2_ppm)
    return sigma * air_column_number(pressure_hpa, latitude_deg, altitude_m, co2_ppm)


def _angstrom(name_ref, wavelength_nm, value_ref, angstrom_exponent, reference_nm):
    w = check_wavelengths("wavelength_nm", wavelength_nm)
    v = check_nonnegative(name_ref, as_float_array(name_ref, value_ref))
    a = check_finite("angstrom_exponent", as_float_array("angstrom_exponent", angstrom_exponent))
    ref = check_positive("reference_nm", as_float_array("reference_nm", reference_nm))
    # exp(-a log(.)) rather than (.)**(-a): finite gradients in a, at every wavelength
    return v * jnp.exp(-a * jnp.log(w / ref))


def angstrom_optical_depth(wavelength_nm, aod_550, angstrom_exponent, reference_nm=550.0):
    """Aerosol optical depth by Angstrom's law, ``aod_550 (lambda / reference_nm)^(-alpha)``.

    ``aod_550`` is the optical depth at ``reference_nm`` (550 nm unless given).
    """
    return _angstrom("aod_550", wavelength_nm, aod_550, angstrom_exponent, reference_nm)


def angstrom_extinction(wavelength_nm, extinction_ref, angstrom_exponent, reference_nm=550.0):
    """Extinction coefficient (or cross-section) by Angstrom's law, in the units of
    ``extinction_ref``, the value at ``reference_nm``."""
    return _angstrom("extinction_ref", wavelength_nm, extinction_ref, angstrom_exponent,
                     reference_nm)


def _spectrum(name: str, x, check):
    return check(name, as_float_array(name, x, ndim=(0, 1)))


class Species(eqx.Module):
    """One kind of particle: its optical properties per unit density.

    - ``cross_section``: extinction per unit density, a Spectrum (or scalar): [m^2] when the
      density is a number density [1/m^3], or [1/m] per unit of a dimensionless density.
    - ``albedo``: single-scattering albedo in [0, 1] (Spectrum or scalar), or ``None`` for a pure
      absorber (albedo 0, no phase function). Given if and only if ``phase`` is.
    - ``phase``: the phase function, or ``None`` for a pure absorber.
    - ``emission``: emission per unit density [W m^-3 sr^-1 nm^-1 per unit density], or ``None``
      if the species does not emit; the emission coefficient is
      ``emission * density ** emission_power`` (``emission_power = 2`` for recombination lines,
      which scale as n_e^2).

    Absent terms are ``None`` (not zeros), so that :attr:`scatters` and :attr:`emits` are static
    facts and a scene pays only for the physics it contains.
    """

    cross_section: Spectrum
    albedo: Spectrum | None
    phase: AbstractPhaseFunction | None
    emission: Spectrum | None
    emission_power: int = eqx.field(static=True, default=1)

    def __init__(self, cross_section, albedo=None, phase=None, emission=None,
                 emission_power: int = 1):
        self.cross_section = _spectrum("Species.cross_section", cross_section, check_nonnegative)
        if (albedo is None) != (phase is None):
            raise TypeError(
                f"Species: a scattering species needs both albedo= and phase= (got "
                f"albedo={albedo!r}, phase={phase!r}); a pure absorber needs neither."
            )
        if phase is not None and not isinstance(phase, AbstractPhaseFunction):
            raise TypeError(f"Species.phase is a {type(phase).__name__}; allowed: an "
                            f"AbstractPhaseFunction or None.")
        if albedo is not None:
            albedo = _spectrum("Species.albedo",  albedo,
                               lambda n, x: check_closed_range(n, x, 0.0, 1.0))
        if emission is not None:
            emission = _spectrum("Species.emission", emission, check_nonnegative)
        if isinstance(emission_power, bool) or not isinstance(emission_power, int) \
                or emission_power < 1:
            raise ValueError(f"Species.emission_power={emission_power!r} is not allowed: must be "
                             f"an integer >= 1.")
        lengths = {a.shape[0] for a in (self.cross_section, albedo, emission)
                   if a is not None and a.ndim == 1}
        if len(lengths) > 1:
            raise ValueError(
                f"Species: cross_section, albedo and emission have different numbers of "
                f"wavelengths {sorted(lengths)}; allowed: one common length (or scalars)."
            )
        self.albedo = albedo
        self.phase = phase
        self.emission = emission
        self.emission_power = emission_power

    @property
    def scatters(self) -> bool:
        return self.phase is not None

    @property
    def emits(self) -> bool:
        return self.emission is not None

    def sigma_t(self, density) -> Spectrum:
        """Extinction coefficient ``density * cross_section`` for one scalar density."""
        return density * self.cross_section

    def sigma_s(self, density) -> Spectrum:
        """Scattering coefficient ``density * cross_section * albedo``; TypeError if it does not
        scatter (check :attr:`scatters`: an absent term is not a zero)."""
        if not self.scatters:
            raise TypeError("Species.sigma_s: this species is a pure absorber (phase is None).")
        return density * self.cross_section * self.albedo

    def emission_at(self, density) -> Spectrum:
        """Emission coefficient ``emission * density ** emission_power``; TypeError if the
        species does not emit."""
        if not self.emits:
            raise TypeError("Species.emission_at: this species does not emit (emission is None).")
        d = density
        for _ in range(self.emission_power - 1):  # integer power by products: smooth at 0
            d = d * density
        return d * self.emission

    @classmethod
    def rayleigh_air(cls, wavelength_nm, co2_ppm=360.0, depolarization_nm=550.0) -> Species:
        """Dry air molecules: Bodhaine et al. (1999) cross-section per molecule [m^2] (use a
        number density [1/m^3]), albedo 1, and a Rayleigh phase function.

        The phase function has one depolarisation for all wavelengths, the value of
        :func:`depolarization_air` at ``depolarization_nm`` (550 nm: rho = 0.0283); rho varies
        by less than 0.01 over 400-700 nm, a change of ~1e-3 in the phase function.
        """
        xs = rayleigh_cross_section(wavelength_nm, co2_ppm)
        rho = depolarization_air(depolarization_nm, co2_ppm)
        return cls(cross_section=xs, albedo=jnp.ones((), xs.dtype), phase=Rayleigh(rho))

    @classmethod
    def aerosol(cls, wavelength_nm, extinction_550, angstrom_exponent, albedo,
                phase: AbstractPhaseFunction, reference_nm=550.0) -> Species:
        """An aerosol whose extinction per unit density follows Angstrom's law.

        ``cross_section = extinction_550 (lambda / reference_nm)^(-angstrom_exponent)``, in the
        units of ``extinction_550`` (e.g. [1/m] per unit of a dimensionless density profile).
        """
        xs = _angstrom("extinction_550", wavelength_nm, extinction_550, angstrom_exponent,
                       reference_nm)
        return cls(cross_section=xs, albedo=albedo, phase=phase)


def mix_species(species: Sequence[Species], densities):
    """Coefficients of a mix: ``(sigma_t, sigma_s, phase)`` for the given densities.

    ``sigma_t = sum_k density_k sigma_t,k``, ``sigma_s`` likewise over the scattering species,
    and ``phase`` is their sigma_s-weighted mixture (:func:`pmastro.phase.mix`: a single
    scattering species' phase function is returned unchanged, with no mixing cost). With no
    scattering species, ``sigma_s`` and ``phase`` are ``None``. ``densities``: one scalar per
    species (a sequence, or an array of shape (n_species,)).
    """
    species = tuple(species)
    if not species or not all(isinstance(s, Species) for s in species):
        raise TypeError("mix_species: species must be a non-empty sequence of Species.")
    d = as_float_array("mix_species.densities", densities, ndim=1)
    if d.shape[0] != len(species):
        raise ValueError(f"mix_species.densities has {d.shape[0]} entries for {len(species)} "
                         f"species; allowed: one density per species.")
    sigma_t = sum(s.sigma_t(d[k]) for k, s in enumerate(species))
    scat = [(k, s) for k, s in enumerate(species) if s.scatters]
    if not scat:
        return sigma_t, None, None
    parts = [s.sigma_s(d[k]) for k, s in scat]
    shape = jnp.broadcast_shapes(*(p.shape for p in parts))
    parts = [jnp.broadcast_to(p, shape) for p in parts]
    sigma_s = sum(parts)
    phase = mix(tuple(s.phase for _, s in scat), jnp.stack(parts))
    return sigma_t, sigma_s, phase
