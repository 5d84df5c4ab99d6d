"""Fewer azimuthal modes than streams (``n_modes < nstr``) with the Nakajima-Tanaka correction.

TMS replaces the single scattering of the delta-M truncated phase function by the exact one. With
only ``n_modes`` Fourier modes solved, the solution holds the truncated single scattering of those
modes only, so TMS must subtract exactly that part (addition theorem); subtracting the full
Legendre series instead leaves the single scattering of the missing modes subtracted twice.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pmastro.phase import HenyeyGreenstein
from pmastro.planeparallel import Layers, solve
from pmastro.planeparallel._math import assoc_legendre
from pmastro.planeparallel._solver import _nt_corrections

# float64 checks (they used to switch float64 on at import, for every module collected after)
pytestmark = pytest.mark.skipif(not jax.config.jax_enable_x64, reason="float64 checks")

VIEW_MU = [0.1, 0.3, 0.5, 0.7, 0.9, 1.0]
DPHI = [0.0, 60.0, 180.0]


def _solve(ssa, n_modes, nstr=16):
    lay = Layers(jnp.array([0.2, 0.3]), jnp.array([ssa, ssa]),
                 phase=(HenyeyGreenstein(0.75), HenyeyGreenstein(0.6)))
    return solve(lay, mu0=0.5, view_mu=VIEW_MU, view_dphi_deg=DPHI, albedo=0.0, nstr=nstr,
                 n_modes=n_modes)


@pytest.mark.slow  # 20-95 s: keeps the default run under 15 min on 2 cores (README)
def test_truncated_modes_keep_exact_single_scattering():
    """What the missing modes can hold is multiply scattered light only: the change from all 16
    modes to fewer must stay below the multiply scattered share |I - I_single| at every view
    direction (measured: 0.32 / 0.01 / 2e-4 of it at 4 / 8 / 12 modes) and fall as modes are
    added. With the full Legendre series subtracted the change was 87 % / 9 % / 7 % of I at
    ssa = 0.01, where the multiply scattered share is ~1 %."""
    full = _solve(0.01, None)
    i_full = np.asarray(full.toa_up_I)
    ms = np.abs(i_full - np.asarray(full.toa_up_I_single_scatter))
    parts = {m: _solve(0.01, m) for m in (4, 8, 12)}
    worst = [float(np.max(np.abs(np.asarray(p.toa_up_I) - i_full) / ms)) for p in parts.values()]
    assert worst[0] < 0.5, worst
    assert worst[2] < worst[1] < worst[0], worst
    # downward diffuse radiance at the bottom: same bound
    part = parts[4]
    d_full = np.asarray(full.boa_down_diffuse_I)
    d_ms = np.abs(d_full - np.asarray(full.boa_down_I_single_scatter))
    assert np.max(np.abs(np.asarray(part.boa_down_diffuse_I) - d_full) / d_ms) < 0.5


def test_truncated_modes_error_scales_with_multiple_scattering():
    """The difference to all modes grows like the multiply scattered part: from ssa = 0.01 to
    ssa = 0.1 by about 10x (first order in ssa for the double-scattered share), not by a constant
    offset."""
    d = []
    for ssa in (0.01, 0.1):
        full, part = _solve(ssa, None), _solve(ssa, 4)
        d.append(float(np.max(np.abs(np.asarray(part.toa_up_I) - np.asarray(full.toa_up_I))
                              / np.abs(np.asarray(full.toa_up_I)))))
    assert 5.0 < d[1] / d[0] < 20.0, d


def test_mode_sum_of_truncated_phase_equals_legendre_series():
    """With every mode the addition-theorem sum used for n_modes < nstr equals the Legendre
    series of the truncated phase function (the normalisation of Lambda_l^m)."""
    nstr = 12
    rng = np.random.default_rng(3)
    n_l = 40
    pmom = jnp.asarray(np.stack([0.7 ** np.arange(n_l), 0.3 ** np.arange(n_l)]))
    f = pmom[:, nstr]
    gprime = (pmom[:, :nstr] - f[:, None]) / (1.0 - f[:, None])
    ssa = jnp.array([0.9, 0.5])
    tau = jnp.array([0.3, 1.2])
    wf = ssa * f
    tau_s, omega_s = (1 - wf) * tau, ssa * (1 - f) / (1 - wf)
    mu0 = jnp.asarray(0.43)
    view_mu = jnp.asarray(np.sort(rng.uniform(0.05, 1.0, 5)))
    dphi = jnp.deg2rad(jnp.array([0.0, 35.0, 110.0, 180.0]))
    ph = jnp.ones((2, 4, 5))
    ms = np.arange(nstr)
    ls = np.arange(nstr)
    modes = (assoc_legendre(mu0, nstr, nstr), assoc_legendre(view_mu, nstr, nstr),
             jnp.asarray((-1.0) ** (ls[None, :] + ms[:, None])),
             jnp.cos(jnp.asarray(ms, float)[:, None] * dphi[None, :]))
    args = (pmom, gprime, f, ssa, omega_s, tau, tau_s, ph, ph, mu0, view_mu, dphi)
    a = jax.jit(lambda *x: _nt_corrections(*x, nstr=nstr))(*args)
    b = jax.jit(lambda m, *x: _nt_corrections(*x, nstr=nstr, modes=m))(modes, *args)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_allclose(np.asarray(y), np.asarray(x), rtol=1e-11, atol=1e-14)


@pytest.mark.slow  # 20-95 s: keeps the default run under 15 min on 2 cores (README)
def test_modes_in_chunks_equal_modes_at_once(monkeypatch):
    """Deep columns solve their modes in chunks of ``MODE_CHUNK`` (lax.map) instead of all at
    once (vmap), only for speed: forced on for this small column, with a mode count that leaves
    a remainder (7 = 4 + 3), every output must agree with the one-vmap solution to rounding."""
    from pmastro.planeparallel import _solver as S

    def run(chunk_from):
        monkeypatch.setattr(S, "MODE_CHUNK_FROM", chunk_from)
        jax.clear_caches()
        return _solve(0.9, 7, nstr=8)

    at_once, chunked = run(10**9), run(0)
    for name in ("toa_up_I", "boa_down_diffuse_I", "toa_up", "boa_diffuse_down", "S_bottom"):
        a, b = np.asarray(getattr(at_once, name)), np.asarray(getattr(chunked, name))
        np.testing.assert_allclose(b, a, rtol=1e-12, atol=1e-15, err_msg=name)
