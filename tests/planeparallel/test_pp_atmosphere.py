"""Rayleigh + aerosol atmosphere model: the case-d layering and its solution."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _pp_common import load_cases, rel_err

from pmastro.phase import DoubleHG
from pmastro.planeparallel import Atmosphere, solve

pytestmark = pytest.mark.skipif(not jax.config.jax_enable_x64,
                                reason="the solver is validated in float64")


def test_case_d_layers_and_solution():
    case = [c for c in load_cases() if c["id"] == "d_earthlike_450nm"][0]
    ref_layers = case["inputs"]["layers"]
    lay = Atmosphere().layers(450.0)
    tau_ref = np.array([x["dtau"] for x in ref_layers])
    # our Rayleigh tau is Bodhaine's physical route; the reference used his eq. 30 (1e-6 apart)
    np.testing.assert_allclose(lay.tau, tau_ref, rtol=5e-6)
    np.testing.assert_allclose(lay.ssa, [x["ssa"] for x in ref_layers], rtol=1e-6)
    exact = Atmosphere().layers(450.0, rayleigh_tau=0.221106)
    np.testing.assert_allclose(exact.tau, tau_ref, rtol=2e-6)
    inp = case["inputs"]
    s = solve(lay, mu0=inp["mu0"], view_mu=inp["view_mu"], view_dphi_deg=inp["view_dphi_deg"],
              albedo=0.1, nstr=16)
    assert rel_err(s.toa_up_reflectance, case["outputs"]["toa_up_reflectance"]) < 1.0
    assert rel_err(s.boa_down_diffuse_I, case["outputs"]["boa_down_diffuse_I"]) < 1.0


def test_absorber_and_vmap_over_wavelength():
    atm = Atmosphere(aod_550=0.3, aerosol_phase=DoubleHG(0.8, -0.3, 0.9), absorber_tau=0.05,
                     n_layers=8)
    wl = jnp.array([450.0, 550.0, 650.0])

    def refl(w):
        s = solve(atm.layers(w), mu0=0.6, view_mu=jnp.array([0.5, 1.0]),
                  view_dphi_deg=jnp.array([0.0]), nstr=8)
        return s.path_reflectance[0], s.T_mu0_total

    batched = jax.jit(jax.vmap(refl))(wl)
    for i in range(3):
        one = refl(wl[i])
        np.testing.assert_allclose(batched[0][i], one[0], rtol=1e-10)
    lay = atm.layers(550.0)
    assert abs(float(jnp.sum(lay.tau)) - (0.3 + 0.05 + 0.0970652)) < 1e-4
    assert np.all(np.diff(np.asarray(batched[0][:, 1])) < 0)  # bluer sky is brighter
