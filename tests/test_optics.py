"""Optics: Rayleigh scattering of air (Bodhaine et al. 1999), Angstrom aerosols, species, mixing.

Published references used here (see tests/references.py for the formulas):

- Bodhaine, Wood, Dutton & Slusser (1999), J. Atmos. Oceanic Technol. 16, 1854-1861, eq. 30:
  their published fit to their own Rayleigh optical depths for 1013.25 hPa, 45 deg latitude, sea
  level and 360 ppm CO2. The eq. 30 coefficients were checked against several independent public
  codes that quote them identically. Table 3 of the paper (the computed optical depths) could
  *not* be consulted for this test, so no Table 3 number is asserted; eq. 30 stands in for it.
- Hansen & Travis (1974), Space Sci. Rev. 16, 527: an older, independent fit (Edlen refractive
  index, constant depolarisation), expected to agree to a few 1e-3 in the visible.
- colour-science's implementation of the same Bodhaine equations (optional, independent code).
"""

import os
import sys

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import references as ref  # noqa: E402

from pmastro import optics  # noqa: E402
from pmastro.optics import Species, mix_species  # noqa: E402
from pmastro.phase import HenyeyGreenstein, Isotropic, Mixture, Rayleigh  # noqa: E402

X64 = jax.config.jax_enable_x64
WL = jnp.asarray([400.0, 550.0, 700.0])


# --------------------------------------------------------------------------- Rayleigh of air


def test_rayleigh_optical_depth_matches_bodhaine_eq30():
    """tau at 400, 550, 700 nm (1013.25 hPa, 45 deg, sea level, 360 ppm) against Bodhaine et al.
    (1999) eq. 30: 0.360213, 0.0970652, 0.0364209. Our full calculation (eqs. 2, 4, 10-11, 18-19,
    23) differs from the fit by 1.4e-6, 3.4e-5 and 9.4e-5 relative; asserted: 2e-4 relative
    (float32: 3e-4)."""
    tau = np.asarray(optics.rayleigh_optical_depth(WL))
    want = ref.bodhaine_eq30_tau(np.asarray(WL) / 1000.0)
    np.testing.assert_allclose(want, [0.360213, 0.0970652, 0.0364209], rtol=2e-6)  # the fit itself
    np.testing.assert_allclose(tau, want, rtol=2e-4 if X64 else 3e-4)
    # the defaults are the conditions of eq. 30
    np.testing.assert_array_equal(
        tau, optics.rayleigh_optical_depth(WL, pressure_hpa=1013.25, latitude_deg=45.0,
                                           altitude_m=0.0, co2_ppm=360.0))


def test_rayleigh_optical_depth_close_to_hansen_travis():
    """Second, independent check: Hansen & Travis (1974) fit, within 0.5 % at 400-700 nm (the
    observed differences are 0.04 %, 0.21 % and 0.29 %)."""
    tau = np.asarray(optics.rayleigh_optical_depth(WL))
    np.testing.assert_allclose(tau, ref.hansen_travis_tau(np.asarray(WL) / 1000.0), rtol=5e-3)


def test_wavelength_scaling_and_pressure_linearity():
    tau = optics.rayleigh_optical_depth(jnp.asarray([400.0, 800.0]))
    ratio = float(tau[0] / tau[1])
    assert 16.0 < ratio < 20.0  # lambda^-4 steepened by dispersion of n and F
    p = optics.rayleigh_optical_depth(WL, pressure_hpa=506.625)
    np.testing.assert_allclose(p, 0.5 * optics.rayleigh_optical_depth(WL),
                               rtol=1e-14 if X64 else 1e-6)
    high = optics.rayleigh_optical_depth(550.0, altitude_m=3000.0)
    low = optics.rayleigh_optical_depth(550.0)
    assert float(high) > float(low)  # same pressure, weaker gravity aloft: more molecules
    assert optics.rayleigh_optical_depth(550.0).shape == ()


def test_king_factor_and_depolarisation_of_air():
    """F(air) at 550 nm, 360 ppm from eqs. 5, 6 and 23 by hand: F(N2) = 1.0350479,
    F(O2) = 1.1021609, F(air) = (78.084 F(N2) + 20.946 F(O2) + 0.934 + 0.036 * 1.15) / 100.000
    = 1.048819 (not 1.0480: that is Young's 1981 constant). rho = 6 (F - 1) / (7 F + 3) =
    0.028324."""
    f = float(optics.king_factor_air(550.0))
    np.testing.assert_allclose(f, 1.048819, rtol=1e-6)
    rho = float(optics.depolarization_air(550.0, 360.0))
    np.testing.assert_allclose(rho, 0.028324, rtol=2e-5)
    np.testing.assert_allclose((6 + 3 * rho) / (6 - 7 * rho), f, rtol=1e-12 if X64 else 1e-6)
    fs = np.asarray(optics.king_factor_air(jnp.asarray([250.0, 400.0, 1000.0])))
    assert np.all(np.diff(fs) < 0) and 1.04 < fs[-1] < fs[0] < 1.07


def test_against_colour_science_implementation():
    """colour-science implements the same equations independently. Its cross-section evaluates n
    at 300 ppm whatever the CO2 argument, so compare cross-sections at 300 ppm."""
    rayleigh = pytest.importorskip("colour.phenomena.rayleigh")
    lam_um = np.asarray([0.3, 0.4, 0.55, 0.7, 1.0])
    wl = jnp.asarray(lam_um * 1000.0)
    rtol = 1e-12 if X64 else 2e-6
    np.testing.assert_allclose(optics.king_factor_air(wl, 360.0),
                               rayleigh.F_air_Bodhaine1999(lam_um, 360.0), rtol=rtol)
    np.testing.assert_allclose(optics.refractive_index_air(wl, 360.0),
                               rayleigh.air_refraction_index_Bodhaine1999(lam_um, 360.0),
                               rtol=1e-15 if X64 else 1e-7)
    xs = rayleigh.scattering_cross_section(lam_um * 1e-4, 300.0, 288.15, 6.0221367e23)  # cm^2
    # N_s there is A/22.4141 L * 273.15/288.15 = 2.5468999e19 vs 2.546899e19 cm^-3 here
    np.testing.assert_allclose(optics.rayleigh_cross_section(wl, 300.0), xs * 1e-4,
                               rtol=2e-6 if X64 else 1e-5)
    for lat, z in [(45.0, 0.0), (0.0, 1500.0), (70.0, 3000.0)]:
        g = rayleigh.gravity_List1968(lat, 0.73737 * z + 5517.56) * 1e-2  # eqs. 10-11 at z_c
        np.testing.assert_allclose(optics.column_gravity(lat, z), g, rtol=1e-12 if X64 else 1e-6)


def test_cross_section_value_and_float32_safety():
    """sigma(550 nm, 360 ppm) = 4.5105e-31 m^2 (= 4.5105e-27 cm^2, the eq. 2 value); the
    evaluation order keeps it representable in float32 (lambda^4 N_s^2 would overflow)."""
    s = optics.rayleigh_cross_section(550.0)
    np.testing.assert_allclose(s, 4.51054e-31, rtol=2e-5)
    s32 = optics.rayleigh_cross_section(jnp.asarray(550.0, jnp.float32))
    assert np.isfinite(np.asarray(s32)) and abs(float(s32) / 4.51054e-31 - 1) < 1e-4
    n = optics.air_column_number()
    np.testing.assert_allclose(optics.rayleigh_optical_depth(550.0), s * n,
                               rtol=1e-14 if X64 else 1e-6)
    np.testing.assert_allclose(n, 101325.0 * 6.0221367e23 / (1e-3 * (15.0556 * 360e-6 + 28.9595)
                                                            * 9.789157836), rtol=1e-9 if X64
                               else 1e-6)


def test_rayleigh_is_differentiable():
    g = jax.jit(jax.grad(lambda w, p, c: optics.rayleigh_optical_depth(w, p, 45.0, 0.0, c),
                         argnums=(0, 1, 2)))(jnp.asarray(550.0), jnp.asarray(1000.0),
                                             jnp.asarray(400.0))
    assert all(np.isfinite(np.asarray(x)) for x in g)
    assert float(g[0]) < 0 and float(g[1]) > 0
    if X64:
        check_grads(jax.jit(lambda w, p: optics.rayleigh_optical_depth(w, p)),
                    (WL, jnp.asarray(900.0)), order=1, modes=("fwd", "rev"))


@pytest.mark.parametrize("bad", [0.0, -5.0, [400.0, -1.0], float("nan")])
def test_bad_wavelength_named(bad):
    with pytest.raises(ValueError, match=r"wavelength_nm"):
        optics.rayleigh_cross_section(bad)
    with pytest.raises(ValueError, match=r"wavelength_nm"):
        optics.rayleigh_optical_depth(bad)
    with pytest.raises(ValueError, match=r"wavelength_nm"):
        optics.angstrom_optical_depth(bad, 0.1, 1.3)


def test_bad_atmosphere_parameters_named():
    with pytest.raises(ValueError, match=r"pressure_hpa=0\.0.*> 0"):
        optics.rayleigh_optical_depth(550.0, pressure_hpa=0.0)
    with pytest.raises(ValueError, match=r"latitude_deg=95\.0.*\[-90\.0, 90\.0\]"):
        optics.rayleigh_optical_depth(550.0, latitude_deg=95.0)
    with pytest.raises(ValueError, match=r"co2_ppm=-1\.0.*>= 0"):
        optics.king_factor_air(550.0, co2_ppm=-1.0)
    with pytest.raises(ValueError, match=r"altitude_m"):
        optics.air_column_number(altitude_m=float("inf"))
    with pytest.raises(ValueError, match=r"aod_550=-0\.1"):
        optics.angstrom_optical_depth(550.0, -0.1, 1.0)


# --------------------------------------------------------------------------- aerosols


def test_angstrom_law_exact():
    wl = jnp.asarray([340.0, 440.0, 550.0, 870.0, 1020.0])
    tau = optics.angstrom_optical_depth(wl, 0.25, 1.4)
    rtol = 1e-14 if X64 else 1e-6
    np.testing.assert_allclose(tau, 0.25 * (np.asarray(wl) / 550.0) ** -1.4, rtol=rtol)
    assert float(tau[2]) == pytest.approx(0.25, rel=rtol)
    ext = optics.angstrom_extinction(wl, 2e-4, 0.8, reference_nm=500.0)
    np.testing.assert_allclose(ext, 2e-4 * (np.asarray(wl) / 500.0) ** -0.8, rtol=rtol)
    # ratio at two wavelengths gives the exponent back
    a = -np.log(float(tau[0] / tau[3])) / np.log(340.0 / 870.0)
    assert a == pytest.approx(1.4, rel=1e-12 if X64 else 1e-5)
    d = jax.jit(jax.grad(lambda a_: optics.angstrom_optical_depth(wl, 0.25, a_).sum()))(
        jnp.asarray(0.0))
    np.testing.assert_allclose(d, -0.25 * np.log(np.asarray(wl) / 550.0).sum(), rtol=rtol)


# --------------------------------------------------------------------------- species


def test_species_validation_named():
    with pytest.raises(ValueError, match=r"Species\.cross_section=.*-1\..*>= 0"):
        Species(cross_section=[1.0, -1.0])
    with pytest.raises(ValueError, match=r"Species\.albedo=1\.5.*\[0\.0, 1\.0\]"):
        Species(cross_section=1.0, albedo=1.5, phase=Isotropic())
    with pytest.raises(ValueError, match=r"Species\.emission=-2\.0"):
        Species(cross_section=1.0, emission=-2.0)
    with pytest.raises(ValueError, match=r"Species\.cross_section"):
        Species(cross_section=float("inf"))
    with pytest.raises(TypeError, match=r"albedo= and phase="):
        Species(cross_section=1.0, albedo=0.5)
    with pytest.raises(TypeError, match=r"albedo= and phase="):
        Species(cross_section=1.0, phase=Isotropic())
    with pytest.raises(TypeError, match=r"Species\.phase"):
        Species(cross_section=1.0, albedo=0.5, phase="hg")
    with pytest.raises(ValueError, match=r"Species\.emission_power=0"):
        Species(cross_section=1.0, emission=1.0, emission_power=0)
    with pytest.raises(ValueError, match=r"different numbers of wavelengths"):
        Species(cross_section=[1.0, 2.0], albedo=[0.5, 0.5, 0.5], phase=Isotropic())


def test_species_coefficients():
    sp = Species(cross_section=[2.0, 4.0], albedo=[0.5, 0.25], phase=Isotropic(),
                 emission=[1.0, 3.0], emission_power=2)
    assert sp.scatters and sp.emits
    np.testing.assert_allclose(sp.sigma_t(3.0), [6.0, 12.0])
    np.testing.assert_allclose(sp.sigma_s(3.0), [3.0, 3.0])
    np.testing.assert_allclose(sp.emission_at(3.0), [9.0, 27.0])
    assert np.isfinite(jax.grad(lambda d: sp.emission_at(d).sum())(0.0))
    absorber = Species(cross_section=1e-3)
    assert not absorber.scatters and not absorber.emits
    with pytest.raises(TypeError, match="pure absorber"):
        absorber.sigma_s(1.0)
    with pytest.raises(TypeError, match="does not emit"):
        absorber.emission_at(1.0)


def test_species_constructors():
    air = Species.rayleigh_air(WL)
    np.testing.assert_array_equal(air.cross_section, optics.rayleigh_cross_section(WL))
    assert isinstance(air.phase, Rayleigh)
    np.testing.assert_allclose(air.phase.depolarization, optics.depolarization_air(550.0, 360.0))
    np.testing.assert_allclose(air.sigma_s(2.5e25), air.sigma_t(2.5e25))
    aer = Species.aerosol(WL, 1e-4, 1.3, 0.92, HenyeyGreenstein(0.7))
    np.testing.assert_allclose(aer.cross_section, 1e-4 * (np.asarray(WL) / 550.0) ** -1.3,
                               rtol=1e-14 if X64 else 1e-6)
    np.testing.assert_allclose(aer.sigma_s(1.0), 0.92 * aer.cross_section)
    with pytest.raises(ValueError, match=r"Species\.albedo"):
        Species.aerosol(WL, 1e-4, 1.3, -0.1, HenyeyGreenstein(0.7))


def test_mix_species_sums_and_sigma_s_weighted_phase():
    air = Species.rayleigh_air(WL)
    aer = Species.aerosol(WL, 1e-4, 1.3, 0.9, HenyeyGreenstein(0.7))
    ozone = Species(cross_section=jnp.asarray([1e-26, 3e-25, 5e-26]))  # pure absorber
    d = jnp.asarray([2.0e25, 0.6, 4.0e18])
    sigma_t, sigma_s, phase = mix_species((air, aer, ozone), d)
    st = [air.sigma_t(d[0]), aer.sigma_t(d[1]), ozone.sigma_t(d[2])]
    ss = [air.sigma_s(d[0]), aer.sigma_s(d[1])]
    rtol = 1e-14 if X64 else 1e-6
    np.testing.assert_allclose(sigma_t, sum(st), rtol=rtol)
    np.testing.assert_allclose(sigma_s, sum(ss), rtol=rtol)
    assert isinstance(phase, Mixture) and phase.weights.shape == (2, 3)
    np.testing.assert_allclose(phase.weights, np.stack(ss) / np.asarray(sum(ss)), rtol=1e-12
                               if X64 else 1e-5)
    mu = 0.4
    want = (ss[0] * air.phase.eval(mu) + ss[1] * aer.phase.eval(mu)) / sum(ss)
    np.testing.assert_allclose(phase.eval(mu), want, rtol=1e-12 if X64 else 1e-5)
    # one scatterer: its phase function itself, no mixture
    _, _, single = mix_species((aer, ozone), [1.0, 1.0])
    assert single is aer.phase
    st2, ss2, ph2 = mix_species((ozone,), [2.0])
    assert ss2 is None and ph2 is None
    np.testing.assert_allclose(st2, 2.0 * ozone.cross_section)
    with pytest.raises(ValueError, match=r"mix_species\.densities has 1 entries for 2"):
        mix_species((aer, ozone), [1.0])


def test_mix_species_under_jit_vmap_grad():
    air = Species.rayleigh_air(WL)
    aer = Species.aerosol(WL, 1e-4, 1.3, 0.9, HenyeyGreenstein(0.7))

    @eqx.filter_jit
    def f(sp, d):
        st, ss, ph = mix_species(sp, d)
        return st, ph.eval(0.3)

    ds = jnp.asarray([[2.0e25, 0.5], [1.0e25, 0.0], [0.0, 0.0]])
    st, pv = jax.vmap(lambda d: f((air, aer), d))(ds)
    assert st.shape == (3, 3) and pv.shape == (3, 3)
    assert np.all(np.isfinite(pv))  # zero densities: equal weights, not NaN
    grad = eqx.filter_jit(jax.grad(lambda d: f((air, aer), d)[1].sum()))(ds[0])
    assert np.all(np.isfinite(grad))
    grad0 = eqx.filter_jit(jax.grad(lambda d: f((air, aer), d)[1].sum()))(ds[2])
    assert np.all(np.isfinite(grad0))
