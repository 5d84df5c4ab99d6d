"""Atmospheric-correction terms: the formula rebuilds a direct solve; superposition = direct."""

import jax
import numpy as np
import pytest
from _pp_common import load_cases

from pmastro.planeparallel import layers_from_components, solve

pytestmark = pytest.mark.skipif(not jax.config.jax_enable_x64,
                                reason="the solver is validated in float64")

CASES = {c["id"]: c for c in load_cases()}


@pytest.mark.parametrize("cid", ["a_rayleigh_tau0.25_mu0_0.6_A0", "d_earthlike_450nm",
                                 "c_hg_g0.75_ssa0.9_tau1_mu0_0.5"])
@pytest.mark.parametrize("albedo", [0.25, 0.8])
def test_formula_rebuilds_direct_solve(cid, albedo):
    inp = CASES[cid]["inputs"]
    lay = layers_from_components(inp["layers"])
    kw = dict(mu0=inp["mu0"], view_mu=inp["view_mu"], view_dphi_deg=inp["view_dphi_deg"],
              nstr=8)
    terms = solve(lay, albedo=0.0, **kw)
    direct = solve(lay, albedo=albedo, surface="direct", **kw)
    rebuilt = (np.asarray(terms.path_reflectance) + albedo * float(terms.T_mu0_total)
               * np.asarray(terms.T_up)[None, :] / (1.0 - float(terms.S_bottom) * albedo))
    np.testing.assert_allclose(rebuilt, direct.toa_up_reflectance, rtol=1e-3)
    # in fact to ~1e-8 (rounding, thin conservative layers): superposition is exact in the model
    np.testing.assert_allclose(rebuilt, direct.toa_up_reflectance, rtol=1e-7)
    sup = solve(lay, albedo=albedo, **kw)
    for name in ("toa_up_I", "boa_down_diffuse_I", "toa_up", "boa_diffuse_down", "boa_up",
                 "boa_direct_down"):
        np.testing.assert_allclose(getattr(sup, name), getattr(direct, name), rtol=1e-7,
                                   atol=1e-14, err_msg=name)


def test_reference_formula_cases():
    """Case a with A = 0.25 and 0.8: DISORT's reflectance vs the formula from *our* terms."""
    for cid, c in CASES.items():
        if not cid.startswith("a_rayleigh_tau0.5_mu0_0.6"):
            continue
        inp = c["inputs"]
        a = inp["surface"]["albedo"]
        terms = solve(layers_from_components(inp["layers"]), mu0=inp["mu0"],
                      view_mu=inp["view_mu"], view_dphi_deg=inp["view_dphi_deg"], nstr=32)
        rebuilt = (np.asarray(terms.path_reflectance) + a * float(terms.T_mu0_total)
                   * np.asarray(terms.T_up)[None, :] / (1.0 - float(terms.S_bottom) * a))
        np.testing.assert_allclose(rebuilt, c["outputs"]["toa_up_reflectance"], rtol=1e-4)


def test_s_top_equals_s_bottom_for_homogeneous_slab():
    c = CASES["a_rayleigh_tau1_mu0_1_A0"]
    sol = solve(layers_from_components(c["inputs"]["layers"]), mu0=1.0, view_mu=[0.5, 1.0],
                view_dphi_deg=[0.0], nstr=16)
    np.testing.assert_allclose(sol.S_top, sol.S_bottom, rtol=1e-10)


@pytest.mark.slow  # 20-95 s: keeps the default run under 15 min on 2 cores (README)
def test_fisot_and_fluor_sources_by_linearity():
    c = CASES["d_earthlike_450nm"]
    lay = layers_from_components(c["inputs"]["layers"])
    kw = dict(mu0=0.7, view_mu=[0.3, 0.9], view_dphi_deg=[0.0, 90.0], nstr=8, albedo=0.3)
    s_all = solve(lay, fbeam=2.0, fisot=0.1, fluor=0.05, **kw)
    s_dir = solve(lay, fbeam=2.0, fisot=0.1, fluor=0.05, surface="direct", **kw)
    np.testing.assert_allclose(s_all.toa_up_I, s_dir.toa_up_I, rtol=1e-9)
    np.testing.assert_allclose(s_all.boa_up, s_dir.boa_up, rtol=1e-9)
    np.testing.assert_allclose(s_all.toa_diffuse_down, np.pi * 0.1)
