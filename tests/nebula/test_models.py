"""Nebula image models against the renderer, the media classes and closed forms."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import X64
from jax.test_util import check_grads

from pmastro import media, nebula
from pmastro.integrators import EmissionAbsorption
from pmastro.optics import Species
from pmastro.render import render_image
from pmastro.scene import Scene

RTOL = 1e-9 if X64 else 2e-5


def _p(**kw):
    return {k: jnp.asarray(v, dtype=float) for k, v in kw.items()}


def test_shell_with_dust_equals_renderer():
    view = nebula.View(12, 12, 40, 2.0, 1.0)
    kappa, e = 1.5, 2.0
    model = nebula.EmissionImage(nebula.SphericalShellDensity(), view, emissivity=e, power=2,
                                 kappa=kappa)
    p = _p(x0=0.1, y0=-0.05, radius=0.55, width=0.12, log_peak=np.log(1.3), sky=0.0)
    img = model(p)
    box = [[-1.0] * 3, [1.0] * 3]
    sp = Species(kappa, emission=e, emission_power=2)
    m = media.SphericalShell(0.55, 0.12, 1.3, center=(0.1, -0.05, 0.0), species=sp, bounds=box)
    ref = render_image(Scene(m), view.camera(), EmissionAbsorption(40), spp=1)[..., 0]
    np.testing.assert_allclose(img, ref, rtol=RTOL, atol=1e-12)
    assert float(jnp.max(img)) > 0.1


@pytest.mark.parametrize("axis", ["z", "x", "y"])
def test_voxel_views_equal_renderer(axis):
    n = 8
    rng = np.random.default_rng(3)
    dens = rng.uniform(0.0, 1.0, (n, n, n))
    model = nebula.VoxelImages(n, 1.0, (axis,), emissivity=1.7, power=2, kappa=0.8)
    img = model({"log_n": jnp.log(jnp.asarray(dens))})[0]
    g = media.Grid(dens, [[-1.0] * 3, [1.0] * 3],
                   species=Species(0.8, emission=1.7, emission_power=2))
    ref = render_image(Scene(g), nebula.axis_camera(axis, n), EmissionAbsorption(n), spp=1)
    np.testing.assert_allclose(img, ref[..., 0], rtol=RTOL)


def test_ellipsoid_and_bipolar_densities_equal_media():
    pts = jnp.asarray(np.random.default_rng(0).uniform(-0.9, 0.9, (64, 3)))
    e = nebula.EllipsoidalShellDensity()
    pe = _p(x0=0.1, y0=0.05, a=0.7, b=0.5, c=0.4, alpha=0.3, beta=0.8, gamma=-0.4, width=0.2,
            log_peak=np.log(2.0), sky=0.0)
    me = media.EllipsoidalShell([0.7, 0.5, 0.4], 0.2, 2.0, sigma_t=1.0, center=(0.1, 0.05, 0),
                                orientation=(0.3, 0.8, -0.4), bounds=[[-2.0] * 3, [2.0] * 3])
    b = nebula.BipolarDensity()
    pb = _p(x0=-0.1, y0=0.0, waist_radius=0.25, lobe_radius=0.8, width=0.1, sharpness=2.0,
            alpha=0.4, beta=1.0, log_peak=0.0)
    mb = media.BipolarNebula(0.25, 0.8, 0.1, 1.0, sigma_t=1.0, center=(-0.1, 0, 0),
                             orientation=(0.4, 1.0, 0.0), bounds=[[-2.0] * 3, [2.0] * 3])
    for dens, p, m in ((e, pe, me), (b, pb, mb)):
        ours = jax.vmap(lambda x, dens=dens, p=p: dens(p, x))(pts)
        ref = jax.vmap(lambda x, m=m: m.densities(x)[0])(pts)
        np.testing.assert_allclose(ours, ref, rtol=1e-12 if X64 else 1e-5, atol=1e-14)


def test_bipolar_barrel_is_lobes_plus_spheroid():
    """body_power = 2 makes the barrel a spheroidal shell: the density must equal the
    bipolar density plus EllipsoidalShellDensity with a = b = body_a, c = body_c, gamma = 0 on
    the same axis; a boxier power keeps the shell's points on the axes (rho = 1 there)."""
    pts = jnp.asarray(np.random.default_rng(1).uniform(-0.9, 0.9, (64, 3)))
    common = dict(x0=0.05, y0=-0.1, alpha=0.4, beta=1.1)
    lobes = dict(waist_radius=0.2, lobe_radius=0.8, width=0.1, sharpness=3.0, log_peak=-1.0)
    body = dict(body_a=0.35, body_c=0.5, body_power=2.0, body_width=0.15,
                body_log_peak=np.log(1.5))
    pbb = _p(**common, **lobes, **body)
    ours = jax.vmap(lambda x: nebula.BipolarBarrelDensity()(pbb, x))(pts)
    pb = _p(**common, **lobes)
    pe = _p(x0=0.05, y0=-0.1, a=0.35, b=0.35, c=0.5, alpha=0.4, beta=1.1, gamma=0.0,
            width=0.15, log_peak=np.log(1.5))
    ref = jax.vmap(lambda x: nebula.BipolarDensity()(pb, x)
                   + nebula.EllipsoidalShellDensity()(pe, x))(pts)
    np.testing.assert_allclose(ours, ref, rtol=1e-12 if X64 else 1e-5, atol=1e-14)
    # boxy barrel, axis along z (beta = 0): on the axes the body density is its peak
    pbox = _p(x0=0.0, y0=0.0, alpha=0.0, beta=0.0, **{**lobes, "log_peak": -50.0},
              **{**body, "body_power": 6.0})
    on = jnp.asarray([[0.35, 0.0, 0.0], [0.0, 0.35, 0.0], [0.0, 0.0, 0.5]])
    v = jax.vmap(lambda x: nebula.BipolarBarrelDensity()(pbox, x))(on)
    np.testing.assert_allclose(v, 1.5, rtol=1e-10 if X64 else 1e-5)
    corner = jnp.asarray([0.35 / np.sqrt(2), 0.35 / np.sqrt(2), 0.5])  # q = 6: rho < 2^(1/2)
    rho = (1.0 + 1.0) ** (1 / 6)
    np.testing.assert_allclose(nebula.BipolarBarrelDensity()(pbox, corner),
                               1.5 * np.exp(-0.5 * ((rho - 1) / 0.15) ** 2),
                               rtol=1e-9 if X64 else 1e-5)
    g = jax.grad(lambda q: nebula.BipolarBarrelDensity()({**pbox, "body_power": q},
                                                         corner))(jnp.asarray(6.0))
    assert np.isfinite(g)


def test_gaussian_blob_projection_closed_form():
    # optically thin, emission ~ n: image of exp(-r^2/2s^2) is sqrt(2 pi) s exp(-b^2/2s^2)
    s = 0.25
    view = nebula.View(10, 10, 400, 2.0, 2.0)
    gm = nebula.EmissionImage(nebula.GaussianMixtureDensity(1), view, power=1)
    img = gm({"centers": jnp.zeros((1, 3)), "log_sigma": jnp.log(jnp.array([s])),
              "log_amp": jnp.zeros(1), "sky": jnp.asarray(0.0)})
    xs = (np.arange(10) + 0.5) * 0.2 - 1.0
    b2 = xs[None, :] ** 2 + xs[::-1, None] ** 2
    ref = np.sqrt(2 * np.pi) * s * np.exp(-b2 / (2 * s * s))
    np.testing.assert_allclose(img, ref, rtol=1e-6 if X64 else 1e-4, atol=1e-12)


def test_axisymmetric_grid_interpolates_and_projects():
    # g(R, y) = exp(-(R^2 + y^2)/(2 s^2)) on the grid: the projection is again the closed form
    s, nr, ny = 0.3, 40, 40
    dens = nebula.AxisymmetricDensity(nr, ny, 1.5, 1.0)
    r = (np.arange(nr) + 0.5) * 1.5 / nr
    y = (np.arange(ny) + 0.5) * 2.0 / ny - 1.0
    logn = -(r[None, :] ** 2 + y[:, None] ** 2) / (2 * s * s)
    view = nebula.View(8, 8, 300, 1.6, 1.5)
    model = nebula.EmissionImage(dens, view, power=1)
    img = np.asarray(model({"log_n": jnp.asarray(logn), "sky": jnp.asarray(0.0)}))
    xs = (np.arange(8) + 0.5) * 0.2 - 0.8
    b2 = xs[None, :] ** 2 + xs[::-1, None] ** 2
    ref = np.sqrt(2 * np.pi) * s * np.exp(-b2 / (2 * s * s))
    # bilinear interpolation of a Gaussian on a 0.04-spacing grid: ~1e-3 relative
    np.testing.assert_allclose(img, ref, rtol=0.01, atol=2e-3 * ref.max())


def test_psf_preserves_flux_and_is_gaussian():
    img = jnp.zeros((33, 33)).at[16, 16].set(1.0)
    out = np.asarray(nebula.gaussian_psf(img, 2.0))
    assert abs(out.sum() - 1.0) < 1e-6
    k = np.arange(33) - 16
    g = np.exp(-(k[:, None] ** 2 + k[None, :] ** 2) / 8.0) / (8 * np.pi)
    # the continuous transfer function sampled on the grid: a sampled Gaussian to ~1e-3
    np.testing.assert_allclose(out, g, atol=2e-4)


def test_gradients_match_finite_differences():
    view = nebula.View(5, 5, 10, 2.0, 1.0)
    model = nebula.EmissionImage(nebula.SphericalShellDensity(), view, power=2, kappa=0.7,
                                 psf_sigma_px=0.8)
    names = model.shapes
    theta = jnp.asarray([0.05, -0.02, 0.6, 0.2, 0.1, 0.01])
    assert len(theta) == len(names)
    w = jnp.asarray(np.random.default_rng(1).normal(size=(5, 5)))

    @jax.jit
    def f(th):
        p = dict(zip(names, th, strict=True))
        return jnp.sum(w * model(p))

    if not X64:
        pytest.skip("finite differences need float64")
    check_grads(f, (theta,), order=1, modes=("fwd", "rev"), eps=1e-6)


@pytest.mark.slow
def test_reflection_nebula_renders_and_differentiates():
    # the renderer's single scattering: one compile of value and gradient
    view = nebula.View(4, 4, 8, 2.0, 1.0)
    model = nebula.ReflectionImage(view, kappa=1.0, albedo=0.6, g=0.6, num_steps=8)
    p = _p(radius=0.5, width=0.1, log_peak=0.0, log_intensity=0.0, sky=0.0)
    val, g = jax.jit(jax.value_and_grad(lambda r: jnp.sum(model({**p, "radius": r}))))(
        p["radius"])
    assert np.isfinite(float(g)) and float(val) > 0


def test_regularisers():
    u = jnp.asarray(np.random.default_rng(2).normal(size=(5, 6, 7)))
    assert float(nebula.smoothness(jnp.ones((4, 4)))) == 0.0
    un = np.asarray(u)
    ref = sum(float(np.sum(np.diff(un, axis=a) ** 2)) for a in range(3))
    eps = float(jnp.finfo(u.dtype).eps)  # the sums round at the array's precision
    assert abs(float(jax.jit(nebula.smoothness)(u)) - ref) < max(1e-9, 16 * eps * ref)
    tv = float(nebula.total_variation(jnp.ones((4, 4)), eps=1e-3))
    assert abs(tv - 9 * 1e-3) < max(1e-12, 16 * eps * 9e-3)
    assert np.isfinite(float(jax.jit(jax.grad(nebula.total_variation))(u).sum()))


def test_radial_profile_image_equals_pixel_quadrature():
    view = nebula.View(16, 16, 24, 2.4, 1.2)
    p = _p(x0=0.07, y0=-0.04, radius=0.6, width=0.1, log_peak=0.0, sky=0.1)
    ref = nebula.EmissionImage(nebula.SphericalShellDensity(), view, kappa=0.5)(p)
    err = []
    for nb in (128, 256):
        fast = nebula.RadialEmissionImage(nebula.SphericalShellDensity(), view, kappa=0.5,
                                          nb=nb)(p)
        err.append(float(jnp.max(jnp.abs(fast - ref))))
    # linear interpolation in b (db = 0.013 at nb = 256 against the shell's width 0.1)
    assert err[1] < 5e-3 * float(jnp.max(ref)), err
    assert err[1] < 0.45 * err[0]  # second order in db
