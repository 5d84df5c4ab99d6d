"""Hard cases: grazing sun and view (0.02), tau = 50, ssa = 1 exactly, tau = 1e-8, mu0 = 1/k."""

import jax
import numpy as np
import pytest
from _pp_common import load_checks

from pmastro.phase import HenyeyGreenstein, Isotropic, Rayleigh
from pmastro.planeparallel import Layers, solve

pytestmark = pytest.mark.skipif(not jax.config.jax_enable_x64,
                                reason="the solver is validated in float64")

VIEW = [0.02, 0.1, 0.5, 1.0]
DPHI = [0.0, 90.0, 180.0]


def _all_finite(s):
    for name in ("toa_up_I", "boa_down_diffuse_I", "toa_up", "boa_diffuse_down", "S_bottom",
                 "T_up", "path_reflectance"):
        assert np.all(np.isfinite(np.asarray(getattr(s, name)))), name


@pytest.mark.parametrize("phase", [Rayleigh(), HenyeyGreenstein(0.8)], ids=["rayleigh", "hg"])
@pytest.mark.parametrize("tau", [1.0, 50.0])
def test_conservative_energy_and_grazing(phase, tau):
    """ssa = 1 exactly, mu0 = mu = 0.02, tau up to 50: finite, R + T = 1, nstr-converged."""
    lay = Layers([tau * 0.3, tau * 0.7], [1.0, 1.0], phase=phase)
    res = {}
    for nstr in (16, 32):
        s = solve(lay, mu0=0.02, view_mu=VIEW, view_dphi_deg=DPHI, nstr=nstr)
        _all_finite(s)
        assert np.all(np.asarray(s.toa_up_I) >= 0)
        r_t = (float(s.toa_up) + float(s.boa_direct_down) + float(s.boa_diffuse_down)) / 0.02
        assert abs(r_t - 1.0) < 2e-5
        res[nstr] = np.asarray(s.toa_up_reflectance)
    np.testing.assert_allclose(res[16], res[32], rtol=2e-2)


def test_semi_infinite_isotropic_exact_h_function():
    """tau = 50 (effectively semi-infinite) vs Chandrasekhar's exact solution (checks.json)."""
    chk = load_checks()["checks"]["semi_infinite_isotropic_H_function"]["cases"]
    for c in chk:
        lay = Layers([50.0], [c["ssa"]], phase=Isotropic())
        s = solve(lay, mu0=c["mu0"], view_mu=c["view_mu"], view_dphi_deg=[0.0], nstr=32)
        np.testing.assert_allclose(np.asarray(s.toa_up_I)[0], c["I_exact"], rtol=1e-6)
        np.testing.assert_allclose(float(s.toa_up) / c["mu0"], c["plane_albedo_exact"], rtol=1e-6)


@pytest.mark.parametrize("phase", [Rayleigh(), HenyeyGreenstein(0.75)], ids=["rayleigh", "hg"])
def test_thin_layer_is_single_scattering(phase):
    """tau = 1e-8: the full solution equals the exact single-scattering closed form."""
    tau, mu0 = 1e-8, 0.02
    lay = Layers([tau], [0.9], phase=phase)
    s = solve(lay, mu0=mu0, view_mu=VIEW, view_dphi_deg=DPHI, nstr=16)
    _all_finite(s)
    mu = np.asarray(VIEW)[None, :]
    ph = np.radians(DPHI)[:, None]
    c_up = -mu * mu0 + np.sqrt(1 - mu**2) * np.sqrt(1 - mu0**2) * np.cos(ph)
    p = 4 * np.pi * np.asarray(phase.eval(c_up))
    exact = 0.9 * p / (4 * np.pi) * mu0 / (mu0 + mu) * -np.expm1(-tau * (1 / mu + 1 / mu0))
    np.testing.assert_allclose(s.toa_up_I, exact, rtol=1e-6)
    np.testing.assert_allclose(s.toa_up_I_single_scatter, exact, rtol=1e-12)


def test_beam_eigenvalue_coincidence():
    """mu0 at a quadrature node (k = 1/mu0 for the unscattered modes) and just beside it."""
    from pmastro.planeparallel._math import double_gauss

    node = float(double_gauss(8)[0][3])
    lay = Layers([0.5, 2.0], [0.3, 0.999], phase=HenyeyGreenstein(0.6))
    out = []
    for mu0 in (node, node * (1 + 1e-9), node * (1 - 3e-6), node * (1 + 3e-6)):
        s = solve(lay, mu0=mu0, view_mu=[0.2, 0.7], view_dphi_deg=[0.0, 180.0], nstr=16)
        _all_finite(s)
        out.append(np.asarray(s.toa_up_reflectance))
    for o in out[1:]:
        np.testing.assert_allclose(o, out[0], rtol=1e-4)
