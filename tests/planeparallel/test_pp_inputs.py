"""Bad input raises a named ValueError (DISORT returns zeros instead)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pmastro.phase import HenyeyGreenstein, Rayleigh
from pmastro.planeparallel import Layers, solve

GOOD = dict(mu0=0.6, view_mu=[0.2, 0.6, 1.0], view_dphi_deg=[0.0, 180.0], nstr=8)


def _layers(**kw):
    args = dict(tau=[0.5], ssa=[0.9], phase=HenyeyGreenstein(0.7))
    args.update(kw)
    return Layers(**args)


@pytest.mark.parametrize("view_mu, match", [
    ([0.6, 0.2], r"view_mu=\[0.6, 0.2\].*sorted, strictly increasing"),
    ([0.2, 0.2], r"view_mu.*strictly increasing"),
    ([0.0, 0.5], r"view_mu.*\(0, 1\]"),
    ([-0.5, 0.5], r"view_mu.*\(0, 1\]"),
    ([0.5, 1.2], r"view_mu.*\(0, 1\]"),
    ([0.5, np.nan], r"view_mu.*finite"),
])
def test_bad_view_cosines(view_mu, match):
    with pytest.raises(ValueError, match=match):
        solve(_layers(), **{**GOOD, "view_mu": view_mu})


@pytest.mark.parametrize("mu0", [0.0, -0.3, 1.0001])
def test_mu0_outside_range(mu0):
    with pytest.raises(ValueError, match=r"mu0=.*not allowed: must lie in \(0, 1\]"):
        solve(_layers(), **{**GOOD, "mu0": mu0})


def test_negative_optical_depth():
    with pytest.raises(ValueError, match=r"Layers.tau=.*-0.1.*must be >= 0"):
        _layers(tau=[0.5, -0.1], ssa=[0.9, 0.9])


@pytest.mark.parametrize("ssa", [-0.01, 1.01])
def test_ssa_outside_unit_interval(ssa):
    with pytest.raises(ValueError, match=r"Layers.ssa=.*closed interval \[0.0, 1.0\]"):
        _layers(ssa=[ssa])


def test_too_few_phase_moments():
    lay = Layers([0.5], [0.9], pmom=np.array([[1.0, 0.7, 0.49, 0.343]]))
    with pytest.raises(ValueError, match=r"too few phase moments: 4 .* nstr=8; allowed: at least "
                                         r"nstr \+ 1 = 9"):
        solve(lay, **GOOD)


@pytest.mark.parametrize("nstr, match", [(7, "even integer >= 4"), (2, "even integer >= 4"),
                                         (0, "even integer >= 4")])
def test_bad_nstr(nstr, match):
    with pytest.raises(ValueError, match=rf"nstr={nstr} is not allowed: must be an {match}"):
        solve(_layers(), **{**GOOD, "nstr": nstr})


def test_bad_albedo_and_shapes():
    with pytest.raises(ValueError, match=r"albedo=1.5 is not allowed"):
        solve(_layers(), **GOOD, albedo=1.5)
    with pytest.raises(ValueError, match=r"Layers.ssa has shape \(2,\) but Layers.tau has \(1,\)"):
        Layers([0.5], [0.9, 0.9], phase=Rayleigh())
    with pytest.raises(ValueError, match=r"Layers.phase has 1 entries for 2 layers"):
        Layers([0.5, 0.5], [0.9, 0.9], phase=(Rayleigh(),))
    with pytest.raises(TypeError, match=r"exactly one of phase= .* and pmom="):
        Layers([0.5], [0.9])


def test_traced_bad_input_is_reported_by_name():
    """Inside jit the same checks run as eqx.error_if."""
    @jax.jit
    def f(mu0):
        return solve(_layers(), **{**GOOD, "mu0": mu0}).toa_up

    assert np.isfinite(float(f(jnp.asarray(0.5))))
    with pytest.raises(Exception, match=r"mu0 must lie in \(0, 1\]"):
        jax.block_until_ready(f(jnp.asarray(1.5)))


def test_input_kinds_give_the_same_solution():
    # concrete inputs now reach the jitted solve as NumPy arrays (no eager device conversion):
    # Python scalars and lists, NumPy arrays and scalars, and jax arrays give identical results
    lay = _layers()
    kinds = [
        dict(mu0=0.6, view_mu=[0.2, 0.6, 1.0], view_dphi_deg=[0.0, 180.0], albedo=0.3),
        dict(mu0=np.float64(0.6), view_mu=np.array([0.2, 0.6, 1.0]),
             view_dphi_deg=np.array([0.0, 180.0]), albedo=np.array(0.3)),
        dict(mu0=jnp.asarray(0.6), view_mu=jnp.asarray([0.2, 0.6, 1.0]),
             view_dphi_deg=jnp.asarray([0.0, 180.0]), albedo=jnp.asarray(0.3)),
        dict(mu0=0.6, view_mu=[0.2, 0.6, 1], view_dphi_deg=[0, 180], albedo=0.3, fisot=0),
    ]
    sols = [solve(lay, nstr=8, **k) for k in kinds]
    for s in sols[1:]:
        for a, b in zip(jax.tree.leaves(sols[0]), jax.tree.leaves(s), strict=True):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_host_conversion_keeps_jax_dtypes():
    from pmastro._checks import as_float_host

    f = jnp.result_type(float)
    assert as_float_host("x", 0.5).dtype == f and isinstance(as_float_host("x", 0.5), np.ndarray)
    assert as_float_host("x", 0.5, weak_dtype=np.float32).dtype == np.float32  # weak scalar
    assert as_float_host("x", np.float64(0.5), weak_dtype=np.float32).dtype == f  # not weak
    assert as_float_host("x", np.float32([0.5])).dtype == np.float32
    assert as_float_host("x", [1, 2]).dtype == f  # integers: as as_float_array
    with pytest.raises(ValueError, match="x must be 1-D"):
        as_float_host("x", 0.5, ndim=1)
    with pytest.raises(TypeError, match="x must be"):
        as_float_host("x", "0.5")
