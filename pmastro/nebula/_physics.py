"""Physical constants, the H-alpha recombination emissivity and the mass of a density field.

H-alpha emissivity: Osterbrock & Ferland (2006), *Astrophysics of Gaseous Nebulae and Active
Galactic Nuclei*, 2nd ed., Table 4.2 (Case B, n_e = 1e2 cm^-3): ``4 pi j(H beta) / (n_e n_p)``
= 2.20e-25, 1.24e-25, 0.658e-25 erg cm^3 s^-1 at T = 5000, 10000, 20000 K, and the ratio
j(H alpha)/j(H beta) = 3.04, 2.86, 2.75 at the same temperatures. Between the tabulated
temperatures we interpolate log-linearly in log T (the coefficient is close to a power law there).
"""

from __future__ import annotations

import numpy as np

M_H = 1.6735575e-27  # mass of a hydrogen atom [kg]
M_SUN = 1.98847e30  # [kg]
PC = 3.0856775814913673e16  # [m]
ARCSEC = np.pi / (180.0 * 3600.0)  # [rad]

_OF_T = np.array([5000.0, 10000.0, 20000.0])
_OF_HBETA = np.array([2.20e-25, 1.24e-25, 0.658e-25])  # 4 pi j / (n_e n_p) [erg cm^3 s^-1]
_OF_HA_HB = np.array([3.04, 2.86, 2.75])
_ERG_CM3 = 1e-7 * 1e-6  # erg cm^3 s^-1 -> W m^3


def halpha_emissivity(temperature_k: float = 1e4) -> float:
    """Case-B H-alpha emission coefficient ``j / (n_e n_p)`` [W m^3 sr^-1] (O&F 2006 Tab. 4.2).

    Valid for 5000 K <= T <= 20000 K (tabulated range; outside it a ValueError is raised).
    """
    t = float(temperature_k)
    if not (_OF_T[0] <= t <= _OF_T[-1]):
        raise ValueError(f"temperature_k={t!r} is outside the tabulated range [5000, 20000] K "
                         "(Osterbrock & Ferland 2006, Table 4.2).")
    lt = np.log(t)
    hb = np.exp(np.interp(lt, np.log(_OF_T), np.log(_OF_HBETA)))
    ratio = np.interp(lt, np.log(_OF_T), _OF_HA_HB)
    return float(hb * ratio * _ERG_CM3 / (4.0 * np.pi))


def ionised_mass_msun(integral_n_world, length_m, *, mu: float = 1.4):
    """``M = mu m_H * integral n_H dV`` in solar masses.

    ``integral_n_world`` is ``integral n_H dV`` with n_H in [1/m^3] and the volume in world
    units^3; ``length_m`` is the length of one world unit [m]. ``mu = 1.4`` is the mass per H
    nucleus for He/H = 0.1 by number.
    """
    return mu * M_H * np.asarray(integral_n_world) * np.asarray(length_m) ** 3 / M_SUN


def density_scale_recombination(amplitude, *, calibration, length_m, emissivity,
                                filling_factor=1.0, x_e: float = 1.1):
    """Factor turning a model density (whose image is ``amplitude * integral s^2 dl_world`` in
    image units) into n_p [1/m^3] for a recombination line.

    Image units per surface brightness: ``calibration`` [image units per W m^-2 sr^-1]. A clumpy
    gas with volume filling factor ``f`` emits ``f n_e n_p j``; ``n_e = x_e n_p`` (x_e = 1.1 with
    He singly ionised). Returns n_p per unit model density (multiply the model density by it).
    """
    denom = np.asarray(calibration) * emissivity * np.asarray(length_m) \
        * np.asarray(filling_factor) * x_e
    return np.sqrt(np.asarray(amplitude) / denom)
