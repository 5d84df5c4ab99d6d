"""The light cache built from one bundle of rays (pmastro/integrators/_lightcache.py). Point
lights: exact in a homogeneous medium wherever the star is inside the box, converging in a
smooth one against finely marched references, within 1.2x of the marched cache's error where
the cache is looked up, the corner-by-corner march where the star is outside the box, and
gradients through it. Directional lights: exact where the rays leave through the sunward
face, the lookup error and the gradient."""

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import X64, rounding_rtol  # noqa: E402

from pmastro import media, phase
from pmastro.integrators import SingleScattering
from pmastro.integrators._lightcache import point_light_tau
from pmastro.lights import DirectionalLight, PointLight
from pmastro.scene import Scene
from pmastro.transmittance import RayMarching

BOX = np.array([[-1.0, -0.5, -2.0], [1.0, 1.5, 0.0]])  # not a cube, not centred


def corners(box, r):
    c = [np.arange(r + 1) / r * (box[1, k] - box[0, k]) + box[0, k] for k in range(3)]
    z, y, x = np.meshgrid(c[2], c[1], c[0], indexing="ij")
    return np.stack([x, y, z], -1)  # [z, y, x], as the cache


def inside_length(box, pos, p):
    """Length of the segment pos -> p inside the box (slabs)."""
    d = p - pos
    safe = np.where(d == 0.0, 1e-300, d)
    lo, hi = (box[0] - pos) / safe, (box[1] - pos) / safe
    t0 = np.clip(np.max(np.minimum(lo, hi), -1), 0.0, 1.0)
    t1 = np.clip(np.min(np.maximum(lo, hi), -1), 0.0, 1.0)
    return np.maximum(t1 - t0, 0.0) * np.linalg.norm(d, axis=-1)


@pytest.mark.parametrize("r", [7, 12])
@pytest.mark.parametrize("pos", [[0.13, 0.21, -0.77],  # anywhere
                                 [0.0, 0.5, -1.0],  # the box's centre: on a lattice node (r even)
                                 [-0.99, 1.49, -0.01],  # next to a corner of the box
                                 [1.0 / 6.0, 0.3, -1.2]])  # on a lattice plane for r = 12
def test_bundle_is_exact_in_a_homogeneous_grid(r, pos):
    # tau / l is the same for every direction in a homogeneous medium, and two-point
    # Gauss-Legendre is exact for a constant: the cache's corners are exact to rounding
    sig = 3.0
    m = media.Grid(np.ones((8, 8, 8)), BOX, sigma_t=sig, albedo=0.5, phase=phase.Isotropic())
    pos = np.asarray(pos)
    tau = np.asarray(point_light_tau(m, jnp.asarray(pos, m.bounds.dtype), r))[..., 0]
    exact = sig * np.linalg.norm(corners(BOX, r) - pos, axis=-1)
    assert np.abs(tau - exact).max() <= rounding_rtol() * 10 * exact.max()


def _shell(width=0.3, scale=1.0):
    return media.EllipsoidalShell([0.6, 0.5, 0.4], width, sigma_t=6.0 * scale, albedo=0.8,
                                  phase=phase.Isotropic(), center=[0.05, -0.02, 0.0],
                                  orientation=[0.3, 0.4, 0.0])


POS = [0.11, 0.07, -0.05]  # inside the shell, off its centre and off the lattices


def _marched(medium, pts, steps=1024):
    light = PointLight(POS, 1.0)

    def one(p):
        wi, _, dist = light.sample(p, None)
        return RayMarching(steps).optical_depth(medium, p, wi, dist)[0][0]

    return np.asarray(jax.lax.map(jax.vmap(one), jnp.asarray(pts).reshape(-1, 256, 3))).ravel()


def _lookup_rms(sc, x, ref, bundle, r, steps):
    """rms transmittance error of the light cache (bundle or corner marches of ``steps``) of
    resolution ``r`` looked up at the points ``x``, against optical depths ``ref``."""
    from pmastro.integrators import _deterministic as D

    old, D.CACHE_BUNDLE = D.CACHE_BUNDLE, "always" if bundle else "never"
    try:
        integ = SingleScattering(8, light_cache=r, shadow=RayMarching(steps))
        tab = integ.prepare(sc)[0]
    finally:
        D.CACHE_BUNDLE = old
    t = np.asarray(jax.vmap(lambda p: integ._cached_tau(sc, tab, p))(jnp.asarray(x)))[:, 0]
    return np.sqrt(np.mean((np.exp(-t) - np.exp(-ref)) ** 2))


def test_bundle_corners_converge_in_a_smooth_medium():
    if not X64:
        pytest.skip("float64 convergence")
    m = _shell()
    errs = []
    for r in (16, 32):
        tau = np.asarray(point_light_tau(m, jnp.asarray(POS), r))[..., 0].ravel()
        pts = corners(np.asarray(m.bounds), r).reshape(-1, 3)
        pad = (-len(pts)) % 256
        ref = _marched(m, np.concatenate([pts, np.repeat(pts[:1], pad, 0)]))[: len(pts)]
        errs.append(np.abs(tau - ref).mean() / ref.max())
    # measured (2026-12-21): 2.1e-3, 2.0e-4 (the march of 2R steps per corner: 7.6e-5,
    # 1.8e-5); at R = 64 4.8e-5, a quarter: second order from there on
    assert errs[1] / errs[0] < 0.3, errs


def test_bundle_costs_little_accuracy_where_the_cache_is_looked_up():
    # the corners' extra error (their own interpolation between the bundle's directions) is
    # small against the cache's trilinear lookup between corners, which both builds share:
    # transmittance error at random points, bundle against corner-by-corner marches of 2R steps
    if not X64:
        pytest.skip("float64 comparison")

    m = _shell(0.12)
    sc = Scene(m, PointLight(POS, 1.0))
    box = np.asarray(m.bounds)
    x = np.random.default_rng(1).uniform(box[0], box[1], (4096, 3))
    ref = _marched(m, x, 2048)
    rms = {b: _lookup_rms(sc, x, ref, b, 32, 64) for b in (False, True)}
    # measured: rms 3.55e-3 (bundle) against 3.34e-3 (march), 1.06x
    assert rms[True] < 1.2 * rms[False], rms


def test_a_star_outside_the_box_falls_back_to_marching():
    # outside the box the rays' entries would put kinks between the bundle's directions, so
    # prepare marches each corner: its cache equals the march with the integrator's shadow
    m = media.Grid(np.ones((4, 4, 4)), BOX, sigma_t=3.0, albedo=0.5, phase=phase.Isotropic())
    for pos in ([2.5, 2.7, 1.9], [1.0, -0.5, 0.0]):  # outside; on a corner of the box
        sc = Scene(m, PointLight(pos, 1.0))
        integ = SingleScattering(8, light_cache=6, shadow=RayMarching(512))
        table = np.asarray(jax.jit(integ.prepare)(sc)[0])
        tau = table[:, 0].reshape(7, 7, 7)
        exact = 3.0 * inside_length(BOX, np.asarray(pos), corners(BOX, 6))
        assert np.abs(tau - exact).max() < 2e-2 * exact.max(), np.abs(tau - exact).max()


def test_gradient_through_the_bundle_cache():
    if not X64:
        pytest.skip("float64 finite differences")

    from pmastro.integrators import _deterministic as D

    def f(scale):
        integ = SingleScattering(8, light_cache=24)
        tab = integ.prepare(Scene(_shell(0.3, scale), PointLight(POS, 1.0)))[0][:, 0]
        return jnp.sum(jnp.sin(tab))

    old, D.CACHE_BUNDLE = D.CACHE_BUNDLE, "always"  # (by default analytic media march)
    try:
        g = float(jax.grad(f)(1.0))
        h = 1e-5
        fd = (float(f(1.0 + h)) - float(f(1.0 - h))) / (2 * h)
    finally:
        D.CACHE_BUNDLE = old
    assert np.isfinite(g) and abs(g - fd) <= 1e-7 * abs(fd), (g, fd)


# -- directional lights ------------------------------------------------------------------------
def _exit_distance(box, p, w):
    safe = np.where(w == 0.0, 1.0, w)
    t = np.where(w > 0, (box[1] - p) / safe, np.where(w < 0, (box[0] - p) / safe, np.inf))
    return np.min(t, -1), np.argmin(t, -1)


@pytest.mark.parametrize("box", [BOX, np.array([[-1e3, -1e3, -1.0], [1e3, 1e3, 1.0]])])
@pytest.mark.parametrize("w", [[0.0, 0.0, 1.0], [0.6, 0.0, 0.8], [-0.3, 0.5, -0.81],
                               [0.05, -0.02, 0.998]])
def test_directional_bundle_is_exact_where_the_rays_leave_through_the_sunward_face(box, w):
    # in a homogeneous medium the optical depth toward the sun is sigma times the distance to
    # where the ray leaves the box: constant across the rays that leave through the face the
    # bundle's planes are parallel to, so the corners whose rays and neighbours' rays all leave
    # there are exact; beside the other faces it is first order (see the lookups, below)
    from pmastro.integrators._lightcache import directional_light_tau

    sig, r = 3.0, 12
    m = media.Grid(np.ones((4, 4, 4)), box, sigma_t=sig, albedo=0.5, phase=phase.Isotropic())
    w = np.asarray(w) / np.linalg.norm(w)
    tau = np.asarray(directional_light_tau(m, jnp.asarray(w, m.bounds.dtype), r))[..., 0]
    p = corners(box, r)
    dist, face = _exit_distance(box, p, w)
    a = int(np.argmax(np.abs(w) / ((box[1] - box[0]) / r)))  # the bundle's axis
    # keep the corners whose exit, and the exits of points up to 2 cells beside them, are on
    # the sunward face of axis a
    h = (box[1] - box[0]) / r
    ok = face == a
    for k in range(3):
        if k == a:
            continue
        for sgn in (-2, 2):
            q = p.copy()
            q[..., k] += sgn * h[k]
            ok &= _exit_distance(box, q, w)[1] == a
    assert ok.sum() > 0.2 * ok.size
    exact = sig * dist
    assert np.abs(tau - exact)[ok].max() <= rounding_rtol() * 10 * exact.max()


def test_the_directional_bundle_beats_a_marched_cache_at_fewer_samples_and_its_gradient_is_right():
    if not X64:
        pytest.skip("float64 comparison")

    dens = np.load(Path(__file__).resolve().parents[2] / "models/nebulae/shell_density.npy")
    box = np.array([[-1.0, -1.0, -1.0], [1.0, 1.0, 1.0]])

    def scene(scale):
        m = media.Grid(dens, box, sigma_t=8.0 * scale, albedo=0.8, phase=phase.Isotropic())
        return Scene(m, DirectionalLight([0.9, 0.1, 0.42], 1.0))

    x = np.random.default_rng(2).uniform(box[0], box[1], (4096, 3))
    sc = scene(1.0)
    light = sc.delta_lights[0]

    def fine(p):
        return RayMarching(2048).optical_depth(sc.medium, p, light.to_sun, jnp.inf)[0][0]

    ref = np.asarray(jax.lax.map(jax.vmap(fine), jnp.asarray(x).reshape(16, -1, 3))).ravel()
    # the marched cache at R = 32 with 128 steps per corner: 33^3 x 128 = 4.6e6 samples; the
    # bundle at R = 48: 49 x 97^2 x 2 = 9.2e5
    rms = {b: _lookup_rms(sc, x, ref, b, r, 128) for b, r in ((False, 32), (True, 48))}
    # at equal R the bundle's lookups err 1.27-1.38x the marched cache's (R = 32, 48, 64, two
    # suns: benchmarks/scripts/light_cache_bundle_error.py); at a fifth of the samples it is the
    # more accurate (measured: 4.97e-3 against 8.59e-3)
    assert rms[True] < rms[False], rms

    def f(scale):
        tab = SingleScattering(8, light_cache=16).prepare(scene(scale))[0][:, 0]
        return jnp.sum(jnp.sin(tab))

    g = float(jax.grad(f)(1.0))
    h = 1e-5
    fd = (float(f(1.0 + h)) - float(f(1.0 - h))) / (2 * h)
    assert np.isfinite(g) and abs(g - fd) <= 1e-7 * abs(fd), (g, fd)


def test_the_bundle_is_the_default_for_grids_only():
    from pmastro.integrators import _deterministic as D

    grid = media.Grid(np.ones((4, 4, 4)), BOX, sigma_t=3.0, albedo=0.5, phase=phase.Isotropic())
    assert D.CACHE_BUNDLE == "grids"
    assert D._bundled(grid) and D._bundled(media.Sum(grid, _shell()))
    assert not D._bundled(_shell())
