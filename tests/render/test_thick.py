"""Single scattering in optically thick and nearly transparent media: a homogeneous slab lit by
a directional light, against its closed form, at node counts far too coarse for the midpoint
rule (tau = 1e3 over 16 or 64 steps)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import X64  # noqa: E402

from pmastro import media, phase
from pmastro.camera import Orthographic
from pmastro.integrators import SingleScattering
from pmastro.lights import DirectionalLight
from pmastro.render import render, render_image
from pmastro.scene import Scene

# a slab 2 thick and 2e3 wide: the sides are far from the centre pixel's shadow rays
SLAB = [[-1e3, -1e3, -1.0], [1e3, 1e3, 1.0]]
CAM = Orthographic([0, 0, 3.0], [0, 0, 0.0], (0, 1, 0), 0.02, 1, 1)


def slab_closed_form(tau, albedo, g, mu0):
    """Upwelling single-scattered radiance at the top, viewed at the zenith (mu = 1), of a
    slab of vertical optical depth ``tau`` under a unit beam at ``mu0``: albedo p(Theta)
    (1 - exp(-tau (1 + 1/mu0))) / (1 + 1/mu0), Theta between the beam and the zenith."""
    cos = -mu0  # beam travels along -to_sun; the outgoing direction is +z
    p = (1 - g * g) / (4 * np.pi * (1 + g * g - 2 * g * cos) ** 1.5)
    a = 1.0 + 1.0 / mu0
    return albedo * p * -np.expm1(-tau * a) / a


def slab_scene(kind, tau, albedo, g, mu0):
    ph = phase.HenyeyGreenstein(g) if g else phase.Isotropic()
    sig = tau / 2.0
    if kind == "homogeneous":  # closed-form optical depths
        m = media.Homogeneous(sig, albedo, ph, bounds=SLAB)
    else:  # a uniform grid: camera optical depth by quadrature, shadows from the light cache
        m = media.Grid(np.ones((4, 4, 4)), SLAB, sigma_t=sig, albedo=albedo, phase=ph)
    return Scene(m, DirectionalLight([np.sqrt(1 - mu0 * mu0), 0.0, mu0], 1.0))


@pytest.mark.parametrize("kind", ["homogeneous", "grid"])
@pytest.mark.parametrize("tau", [1e-8, 1.0, 30.0, 1e3])
@pytest.mark.parametrize("mu0,g", [(1.0, 0.0), (0.5, 0.9), (0.2, -0.9)])
def test_single_scattering_slab_is_exact_at_any_optical_depth(kind, tau, mu0, g):
    # the integrand along the camera ray is exp(-linear): the log-linear step rule integrates
    # it exactly, and the light cache interpolates the (linear) shadow optical depth exactly.
    # The former midpoint rule with a transmittance cache gave 5e-6 of the value at tau = 1e3
    # over 64 steps (homogeneous), and the grid's cache was up to e^7 too bright over 16.
    n = 16  # the slopes come from optical depths, not transmittances: nothing underflows
    ref = slab_closed_form(tau, 0.8, g, mu0)
    img = render(slab_scene(kind, tau, 0.8, g, mu0), CAM, SingleScattering(n), spp=1)
    rel = abs(float(img[0, 0, 0]) / ref - 1.0)
    assert rel < (1e-9 if X64 else 2e-5), (kind, tau, mu0, g, rel)


def test_single_scattering_gradient_in_thick_and_thin_slabs_is_the_closed_forms():
    # the rule is exact for every parameter value, so its reverse-mode gradient must be the
    # closed form's gradient (also where the midpoint rule's was 100 % off)
    if not X64:
        pytest.skip("float64 comparison")
    mu0 = 0.8

    def f(p):
        sig, alb, g = p
        m = media.Homogeneous(sig, alb, phase.HenyeyGreenstein(g), bounds=SLAB)
        sc = Scene(m, DirectionalLight([0.6, 0.0, mu0], 1.0))
        return render_image(sc, CAM, SingleScattering(16))[0, 0, 0]

    def closed(p):
        sig, alb, g = p
        ph = (1 - g * g) / (4 * jnp.pi * (1 + g * g + 2 * g * mu0) ** 1.5)
        a = 1.0 + 1.0 / mu0
        return alb * ph * -jnp.expm1(-2.0 * sig * a) / a

    for p0 in ([15.0, 0.7, 0.5], [500.0, 1.0, -0.9], [0.3, 0.5, 0.0], [5e-9, 0.3, 0.99]):
        p0 = jnp.asarray(p0)
        np.testing.assert_allclose(f(p0), closed(p0), rtol=1e-12)
        g, ref = jax.grad(f)(p0), jax.grad(closed)(p0)
        assert np.all(np.isfinite(g)), g
        scale = abs(float(closed(p0))) / np.maximum(np.abs(np.asarray(p0)), 1e-3)
        err = np.abs(np.asarray(g - ref))
        assert np.all(err <= 1e-9 * np.abs(np.asarray(ref)) + 1e-12 * scale), (p0, g, ref)


@pytest.mark.parametrize("cache", [4, 16])
@pytest.mark.parametrize("tau", [30.0, 1e3])
def test_light_cache_is_exact_for_a_linear_optical_depth_at_any_resolution(cache, tau):
    # the cache interpolates the shadow optical depth where its curvature is small against
    # its slope squared: exact for the linear shadow optical depth of a homogeneous slab, even
    # with cells of optical depth 250 (1e3 over 4 cells). The former transmittance cache,
    # with its clamped outer half cells, put the whole slab's light in error
    ref = slab_closed_form(tau, 0.8, 0.5, 0.6)
    sc = slab_scene("grid", tau, 0.8, 0.5, 0.6)
    img = render(sc, CAM, SingleScattering(16, light_cache=cache), spp=1)
    rel = abs(float(img[0, 0, 0]) / ref - 1.0)
    assert rel < (1e-9 if X64 else 2e-5), rel
