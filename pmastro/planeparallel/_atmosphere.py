"""Rayleigh + aerosol (+ absorbing layer) atmospheres discretised into plane-parallel layers.

Discretisation rule (documented, as in the DISORT case d references):

- Level altitudes ``z_k = z_top (k / n_layers)^2``, k = 0..n_layers (``grid="quadratic"``, fine
  near the ground where the aerosol is) or ``z_k = z_top k / n_layers`` (``grid="linear"``).
- Each species has an exponential profile with its own scale height H; its optical depth in
  [z_lo, z_hi] is the exact integral ``tau_col (e^{-z_lo/H} - e^{-z_hi/H})``. The column above
  ``z_top`` is folded into the top layer, so the layer sum equals the column value exactly.
- The optional absorbing layer (e.g. ozone) adds a pure absorption optical depth, spread
  uniformly in altitude over [z_abs_bottom, z_abs_top] (exact overlap of each layer with it).
- Layer single-scattering albedo ``(tau_R + w_a tau_a) / tau``; phase function the
  scattering-weighted mixture of Rayleigh and the aerosol's HG / double HG.

Rayleigh optical depth from :func:`pmastro.optics.rayleigh_optical_depth` (Bodhaine et al. 1999,
wavelength and surface pressure dependent); aerosol by Angstrom's law from the AOD at 550 nm.
Everything is ``jnp`` (differentiable in the continuous parameters and vmappable over
wavelength); the grid is static.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from .. import optics
from .._checks import as_float_array, check_closed_range, check_nonnegative, check_positive
from ..phase import AbstractPhaseFunction, HenyeyGreenstein, Rayleigh, mix
from ._api import Layers


class Atmosphere(eqx.Module):
    """Parameters of a Rayleigh + aerosol + absorber atmosphere (all SI-free: km and hPa).

    ``aerosol_phase``: any phase function (HenyeyGreenstein, DoubleHG, ...); default HG(0.7).
    ``rayleigh_scale_height_km`` 8, ``aerosol_scale_height_km`` 1.2 by default.
    ``absorber_tau``: column optical depth of a pure absorber between ``absorber_bottom_km`` and
    ``absorber_top_km`` (0: none).
    """

    aod_550: jnp.ndarray
    angstrom_exponent: jnp.ndarray
    aerosol_ssa: jnp.ndarray
    aerosol_phase: AbstractPhaseFunction
    aerosol_scale_height_km: jnp.ndarray
    rayleigh_scale_height_km: jnp.ndarray
    pressure_hpa: jnp.ndarray
    absorber_tau: jnp.ndarray
    absorber_bottom_km: float = eqx.field(static=True, default=15.0)
    absorber_top_km: float = eqx.field(static=True, default=35.0)
    z_top_km: float = eqx.field(static=True, default=60.0)
    n_layers: int = eqx.field(static=True, default=40)
    grid: str = eqx.field(static=True, default="quadratic")

    def __init__(self, aod_550=0.2, angstrom_exponent=1.3, aerosol_ssa=0.9, aerosol_phase=None,
                 aerosol_scale_height_km=1.2, rayleigh_scale_height_km=8.0,
                 pressure_hpa=1013.25, absorber_tau=0.0, absorber_bottom_km=15.0,
                 absorber_top_km=35.0, z_top_km=60.0, n_layers=40, grid="quadratic"):
        f = lambda n, x: as_float_array(f"Atmosphere.{n}", x, ndim=0)
        self.aod_550 = check_nonnegative("Atmosphere.aod_550", f("aod_550", aod_550))
        self.angstrom_exponent = f("angstrom_exponent", angstrom_exponent)
        self.aerosol_ssa = check_closed_range("Atmosphere.aerosol_ssa",
                                              f("aerosol_ssa", aerosol_ssa), 0.0, 1.0)
        self.aerosol_phase = HenyeyGreenstein(0.7) if aerosol_phase is None else aerosol_phase
        if not isinstance(self.aerosol_phase, AbstractPhaseFunction):
            raise TypeError("Atmosphere.aerosol_phase must be an AbstractPhaseFunction.")
        self.aerosol_scale_height_km = check_positive(
            "Atmosphere.aerosol_scale_height_km",
            f("aerosol_scale_height_km", aerosol_scale_height_km))
        self.rayleigh_scale_height_km = check_positive(
            "Atmosphere.rayleigh_scale_height_km",
            f("rayleigh_scale_height_km", rayleigh_scale_height_km))
        self.pressure_hpa = check_positive("Atmosphere.pressure_hpa",
                                           f("pressure_hpa", pressure_hpa))
        self.absorber_tau = check_nonnegative("Atmosphere.absorber_tau",
                                              f("absorber_tau", absorber_tau))
        if not (0.0 <= absorber_bottom_km < absorber_top_km):
            raise ValueError(f"Atmosphere.absorber_bottom_km={absorber_bottom_km} and "
                             f"absorber_top_km={absorber_top_km}: allowed 0 <= bottom < top.")
        if not z_top_km > 0:
            raise ValueError(f"Atmosphere.z_top_km={z_top_km} must be > 0.")
        if isinstance(n_layers, bool) or not isinstance(n_layers, int) or n_layers < 1:
            raise ValueError(f"Atmosphere.n_layers={n_layers!r} must be an integer >= 1.")
        if grid not in ("quadratic", "linear"):
            raise ValueError(f"Atmosphere.grid={grid!r}; allowed: 'quadratic' or 'linear'.")
        self.absorber_bottom_km = float(absorber_bottom_km)
        self.absorber_top_km = float(absorber_top_km)
        self.z_top_km = float(z_top_km)
        self.n_layers = n_layers
        self.grid = grid

    def levels_km(self) -> np.ndarray:
        """Level altitudes from the ground up, (n_layers + 1,)."""
        k = np.arange(self.n_layers + 1) / self.n_layers
        return self.z_top_km * (k**2 if self.grid == "quadratic" else k)

    def layers(self, wavelength_nm, *, rayleigh_tau=None) -> Layers:
        """Layers (top first) at one wavelength [nm]. ``rayleigh_tau`` overrides the column
        Rayleigh optical depth (default: Bodhaine et al. 1999 at ``pressure_hpa``)."""
        lam = as_float_array("wavelength_nm", wavelength_nm, ndim=0)
        tau_r = (optics.rayleigh_optical_depth(lam, self.pressure_hpa)
                 if rayleigh_tau is None else as_float_array("rayleigh_tau", rayleigh_tau))
        tau_a = optics.angstrom_optical_depth(lam, self.aod_550, self.angstrom_exponent)
        z = jnp.asarray(self.levels_km()[::-1].copy())  # top first
        z_hi, z_lo = z[:-1], z[1:]

        def profile(col, h):
            e_lo = jnp.exp(-z_lo / h)
            e_hi = jnp.exp(-z_hi / h).at[0].set(0.0)  # column above z_top into the top layer
            return col * (e_lo - e_hi)

        d_r = profile(tau_r, self.rayleigh_scale_height_km)
        d_a = profile(tau_a, self.aerosol_scale_height_km)
        overlap = jnp.clip(jnp.minimum(z_hi, self.absorber_top_km)
                           - jnp.maximum(z_lo, self.absorber_bottom_km), 0.0, None)
        d_abs = self.absorber_tau * overlap / (self.absorber_top_km - self.absorber_bottom_km)
        sca_r, sca_a = d_r, self.aerosol_ssa * d_a
        tau = d_r + d_a + d_abs
        sca = sca_r + sca_a
        ssa = jnp.where(tau > 0, sca / jnp.where(tau > 0, tau, 1.0), 0.0)
        ray = Rayleigh()
        phases = tuple(mix((ray, self.aerosol_phase), jnp.stack([sca_r[i], sca_a[i]]))
                       for i in range(self.n_layers))
        return Layers(tau, ssa, phase=phases)
