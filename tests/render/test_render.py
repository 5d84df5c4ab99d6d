"""Renderer against closed forms, independent quadrature, Mitsuba 3 and DISORT."""

import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import X64  # noqa: E402

from pmastro import media, phase
from pmastro.camera import Orthographic, Perspective
from pmastro.integrators import EmissionAbsorption, PathTracer, SingleScattering
from pmastro.lights import DirectionalLight, EnvironmentLight, PointLight
from pmastro.render import render, render_image
from pmastro.scene import Scene
from pmastro.transmittance import RayMarching

DATA = Path(__file__).parents[1] / "data"
ROOT = Path(__file__).parents[2]
BOX = [[-1.0] * 3, [1.0] * 3]


def mitsuba_camera(n=128):
    return Perspective([0, 0, 4.0], [0, 0, 0.0], [0, 1, 0], 30.0, n, n)


def test_homogeneous_cube_single_scattering_matches_independent_quadrature():
    # closed-form camera/shadow optical depths + equiangular nodes about the star; the
    # reference is a 1-D quadrature on 3x3 sub-pixel rays (shared/reference/mitsuba)
    ref = np.load(DATA / "mitsuba/analytic_homog_single.npy")
    scene = Scene(media.Homogeneous(2.0, 0.8, phase.Isotropic(), bounds=BOX),
                  PointLight([0, 0, 0.0], 10.0))
    img = render(scene, mitsuba_camera(), SingleScattering(256, sampling="equiangular"),
                 spp=9)[..., 0]
    rel = np.abs(img / ref - 1)
    tol = 1e-4 if X64 else 3e-4
    assert rel.max() < tol, rel.max()


def test_nebula_shell_single_scattering_matches_mitsuba():
    ref = np.load(DATA / "mitsuba/ref_shell_single.npy")
    se = np.load(DATA / "mitsuba/ref_shell_single_stderr.npy")
    dens = np.load(ROOT / "models/nebulae/shell_density.npy")
    m = media.Grid(dens, BOX, sigma_t=8.0, albedo=0.8, phase=phase.HenyeyGreenstein(0.6))
    scene = Scene(m, PointLight([0, 0, 0.0], 10.0))
    img = render(scene, mitsuba_camera(), SingleScattering(128, light_cache=64), spp=4)[..., 0]
    rel_l2 = np.linalg.norm(img - ref) / np.linalg.norm(ref)
    assert rel_l2 <= 0.016, rel_l2
    # z-scores where the reference's error estimate means something: at the nebula's faint
    # outskirts Mitsuba's delta tracking almost never samples a collision, so a pixel with
    # ref > 0 there rests on one or two events and its stderr equals its value (selection
    # bias: those pixels are > 0 only because an event happened). Keep pixels whose reference
    # relative error is < 50 % (>= ~4 events). Measured: that keeps 8553 of the 9336 ref > 0
    # pixels, carrying 99.9996 % of the reference's flux; over all ref > 0 pixels the rms z is
    # 3.1, driven by 26 one-event pixels with |z| > 10 (ref ~1e-7, ours ~1e-5, which is what
    # Mitsuba's own numpy cross-check also finds there: up to 5e-5 where Mitsuba is 0).
    ok = (ref > 0) & (se < 0.5 * ref)
    assert ref[ok].sum() > 0.9999 * ref.sum()
    z = (img - ref)[ok] / se[ok]
    assert np.sqrt(np.mean(z**2)) <= 1.3
    assert abs(img[ok].sum() / ref[ok].sum() - 1) < 0.005


def test_emission_absorption_homogeneous_slab_closed_form():
    sig, eps, L = 0.7, 2.5, 1.6
    m = media.Homogeneous(sig, emission=eps, bounds=[[-10, -10, 0.0], [10, 10, L]])
    cam = Orthographic([0, 0, 5.0], [0, 0, 0.0], [0, 1, 0], extent=2.0, width=4, height=4)
    img = render(Scene(m), cam, EmissionAbsorption(3), spp=1)
    np.testing.assert_allclose(img, eps / sig * (1 - np.exp(-sig * L)), rtol=1e-10 if X64
                               else 1e-5)
    # oblique: path length L / mu
    mu = 0.6
    cam = Orthographic([0, 4 * np.sqrt(1 - mu**2), 4 * mu], [0, 0, 0.0], [0, 1, 0], 1.0, 2, 2)
    img = render(Scene(m), cam, EmissionAbsorption(5), spp=1)
    np.testing.assert_allclose(img, eps / sig * (1 - np.exp(-sig * L / mu)), rtol=1e-9 if X64
                               else 1e-5)


class _Forbidden(RayMarching):
    def optical_depth(self, *a, **k):
        raise AssertionError("shadow estimator called")


def test_scene_pays_only_for_its_physics():
    # no scattering: no shadow rays are traced at all (the shadow estimator would raise)
    emitter = media.Homogeneous(0.5, emission=1.0, bounds=BOX)
    pl = PointLight([0, 0, 0.0], 1.0)
    integ = SingleScattering(8, shadow=_Forbidden(4))
    cam = mitsuba_camera(4)
    img = render(Scene(emitter, pl), cam, integ, spp=1)
    assert np.all(img > 0)
    # homogeneous scattering medium: closed forms, the shadow estimator is never used
    scat = media.Homogeneous(0.5, 0.5, phase.Isotropic(), bounds=BOX)
    render(Scene(scat, pl), cam, integ, spp=1)
    # a heterogeneous scattering medium does need it
    grid = media.Grid(np.ones((4, 4, 4)), BOX, sigma_t=0.5, albedo=0.5, phase=phase.Isotropic())
    with pytest.raises(AssertionError, match="shadow estimator called"):
        render(Scene(grid, pl), cam, integ, spp=1)
    # and the jaxpr of a non-scattering emission-absorption ray has no loops at all
    jaxpr = jax.make_jaxpr(lambda o, d: EmissionAbsorption(8).radiance(
        Scene(emitter), o, d, None, None))(jnp.array([0, 0, 4.0]), jnp.array([0, 0, -1.0]))
    assert "while" not in str(jaxpr)


def _small_scene(sigma=1.0, albedo=0.7, g=0.3):
    m = media.Homogeneous(sigma, albedo, phase.HenyeyGreenstein(g), bounds=BOX)
    return Scene(m, PointLight([0.3, 0.2, 0.1], 5.0))


def test_path_tracer_one_bounce_equals_single_scattering():
    scene = _small_scene()
    cam = mitsuba_camera(8)
    ss = render(scene, cam, SingleScattering(256, sampling="equiangular"), spp=16)[..., 0]
    passes = [render(scene, cam, PathTracer(1), spp=256, key=jax.random.key(p))[..., 0]
              for p in range(8)]
    pt = np.mean(passes, axis=0)
    se = np.std(passes, axis=0, ddof=1) / np.sqrt(len(passes))
    z = (pt - ss) / se
    # 64 pixels; rms z of a correct estimator is ~1 (chi2_64: P(rms > 1.45) < 1e-3)
    assert np.sqrt(np.mean(z**2)) < 1.45, z
    assert abs(pt.sum() / ss.sum() - 1) < 3 * np.sqrt(np.sum(se**2)) / ss.sum()


def test_white_furnace():
    # albedo 1, closed medium, uniform environment: the radiance is the environment's
    m = media.Homogeneous(3.0, 1.0, phase.HenyeyGreenstein(0.5), bounds=BOX)
    scene = Scene(m, EnvironmentLight(2.0))
    o = jnp.array([0.2, -0.1, 4.0])
    d = jnp.array([0.0, 0.0, -1.0])
    keys = jax.random.split(jax.random.key(11), 8192)
    L = np.asarray(jax.jit(jax.vmap(lambda k: PathTracer(100000, max_events=200000).radiance(
        scene, o, d, k, None)))(keys))[:, 0]
    se = max(L.std(ddof=1) / np.sqrt(L.size), 1e-12)
    assert abs(L.mean() - 2.0) < 3 * se + 1e-9, (L.mean(), se)


def test_path_tracer_slab_matches_disort():
    cases = {c["id"]: c for c in json.loads((DATA / "disort/cases.json").read_text())} \
        if (DATA / "disort/cases.json").exists() else None
    if cases is None:
        pytest.skip("tests/data/disort/cases.json missing")
    case = cases["b_isotropic_ssa0.9_tau1_mu0_0.5"]
    inp = case["inputs"]
    tau, ssa, mu0 = inp["layers"][0]["dtau"], inp["layers"][0]["ssa"], inp["mu0"]
    slab = media.Homogeneous(tau, ssa, phase.Isotropic(),
                             bounds=[[-1e4, -1e4, 0.0], [1e4, 1e4, 1.0]])
    sun = DirectionalLight([np.sqrt(1 - mu0**2), 0.0, mu0], 1.0)
    scene = Scene(slab, sun)
    o = jnp.array([0.0, 0.0, 2.0])
    for mu in (1.0, 0.6):
        d = jnp.array([-np.sqrt(1 - mu**2), 0.0, -mu])  # dphi = 0: looking toward the sun side
        keys = jax.random.split(jax.random.key(3), 20000)
        L = np.asarray(jax.jit(jax.vmap(lambda k, d=d: PathTracer(200).radiance(
            scene, o, d, k, None)))(keys))[:, 0]
        imu = inp["view_mu"].index(mu)
        ref = case["outputs"]["toa_up_I"][0][imu]
        se = L.std(ddof=1) / np.sqrt(L.size)
        assert abs(L.mean() - ref) < 3 * se, (mu, L.mean(), ref, se)


def test_gradients_match_finite_differences():
    if not X64:
        pytest.skip("finite differences need float64")
    cam = Perspective([0, 0, 3.0], [0, 0, 0.0], [0, 1, 0], 40.0, 3, 3)
    light = PointLight([0.1, 0.0, 0.0], 5.0)
    rng = np.random.default_rng(0)
    dens0 = jnp.asarray(rng.random((5, 5, 5)))

    def loss_grid(d):
        m = media.Grid(d, BOX, sigma_t=2.0, albedo=0.7, phase=phase.HenyeyGreenstein(0.4))
        img = render_image(Scene(m, light), cam, SingleScattering(16, shadow=RayMarching(8)))
        return jnp.sum(img**2)

    g = jax.grad(loss_grid)(dens0)
    v = jnp.asarray(rng.normal(size=(5, 5, 5)))
    h = 1e-5
    fd = (loss_grid(dens0 + h * v) - loss_grid(dens0 - h * v)) / (2 * h)
    np.testing.assert_allclose(jnp.sum(g * v), fd, rtol=1e-6)

    def loss_shell(p):
        radius, gg, alb = p
        m = media.SphericalShell(radius, 0.15, 3.0, sigma_t=1.0, albedo=alb,
                                 phase=phase.HenyeyGreenstein(gg), bounds=BOX)
        img = render_image(Scene(m, light), cam, SingleScattering(24, shadow=RayMarching(12)))
        return jnp.sum(img)

    p0 = jnp.array([0.6, 0.5, 0.8])
    g = jax.grad(loss_shell)(p0)
    for k in range(3):
        e = jnp.zeros(3).at[k].set(h)
        fd = (loss_shell(p0 + e) - loss_shell(p0 - e)) / (2 * h)
        np.testing.assert_allclose(g[k], fd, rtol=1e-5, atol=1e-9)
