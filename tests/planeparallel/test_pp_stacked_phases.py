"""Layers evaluate their phase functions as one batch where the layers share a structure
(``Layers._per_layer``): the moments, the exact phase values and their derivatives equal the
per-layer evaluation, and layers of different structure fall back to it."""

import jax
import jax.numpy as jnp
import numpy as np
from conftest import rounding_rtol

from pmastro.phase import DoubleHG, HenyeyGreenstein, Isotropic, Rayleigh, mix
from pmastro.planeparallel import Atmosphere, Layers, _api

COS = jnp.linspace(-1.0, 1.0, 7).reshape(1, 7)


def _loop(layers, f):
    """The reference: one evaluation per layer."""
    return jnp.stack([f(p) for p in layers.phase])


def _check(layers, n=33):
    np.testing.assert_allclose(layers.moments(n), _loop(layers, lambda p: p.legendre(n)),
                               rtol=1e-14, atol=1e-15)
    np.testing.assert_allclose(layers.phase_values(COS, n),
                               4.0 * jnp.pi * _loop(layers, lambda p: p.eval(COS)),
                               rtol=1e-14, atol=1e-15)


def test_atmosphere_column_is_stacked_and_equal_to_per_layer():
    lay = Atmosphere(aerosol_phase=HenyeyGreenstein(0.8), n_layers=12).layers(450.0)
    assert _api._stacked(lay.phase) is not None
    _check(lay)


def test_double_hg_layers_are_stacked_and_equal_to_per_layer():
    phases = tuple(DoubleHG(0.9 - 0.1 * i, -0.4 + 0.1 * i, 0.8) for i in range(4))
    lay = Layers(jnp.ones(4), jnp.full(4, 0.95), phase=phases)
    assert _api._stacked(lay.phase) is not None
    _check(lay)


def test_layers_of_different_structure_fall_back_to_per_layer():
    phases = (Rayleigh(), HenyeyGreenstein(0.5), mix((Rayleigh(), HenyeyGreenstein(0.7)),
                                                      jnp.array([0.3, 0.7])), Isotropic())
    lay = Layers(jnp.ones(4), jnp.full(4, 0.9), phase=phases)
    assert _api._stacked(lay.phase) is None
    _check(lay)


def test_leaves_of_different_shape_fall_back_to_per_layer():
    # mixtures of the same kinds, one with wavelength-dependent weights: shapes differ
    a = mix((Rayleigh(), HenyeyGreenstein(0.7)), jnp.array([0.3, 0.7]))
    b = mix((Rayleigh(), HenyeyGreenstein(0.6)), jnp.array([[0.3, 0.2], [0.7, 0.8]]))
    assert _api._stacked((a, b)) is None
    assert _api._stacked((a, a)) is not None


def test_one_phase_for_all_layers_is_evaluated_once():
    lay = Layers(jnp.ones(5), jnp.full(5, 0.9), phase=HenyeyGreenstein(0.85))
    _check(lay)


def test_stacked_derivatives_equal_per_layer(monkeypatch):
    """Reverse mode through the stacked evaluation (HG moments have a custom derivative) equals
    the per-layer loop, w.r.t. every leaf of the column."""
    lay = Atmosphere(aerosol_phase=HenyeyGreenstein(0.75), n_layers=6).layers(550.0)

    def total(x):
        return jnp.sum(x.moments(40) ** 2) + jnp.sum(jnp.sin(x.phase_values(COS, 40)))

    g_stack = jax.jit(jax.grad(total))(lay)
    monkeypatch.setattr(_api, "STACK_PHASES", False)
    g_loop = jax.jit(jax.grad(total))(lay)
    leaves_s, leaves_l = jax.tree_util.tree_leaves(g_stack), jax.tree_util.tree_leaves(g_loop)
    assert len(leaves_s) == len(leaves_l) > 2
    for s, r in zip(leaves_s, leaves_l, strict=True):
        np.testing.assert_allclose(s, r, rtol=rounding_rtol(), atol=1e-2 * rounding_rtol())
        assert np.all(np.isfinite(s))
