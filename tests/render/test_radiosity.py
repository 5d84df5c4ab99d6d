"""Volumetric radiosity (zonal method): form factors against exact collision probabilities,
the low-albedo limit, agreement with the path tracer, the coarse-to-fine scheme, bad input,
and (slow) the isotropic nebula-shell against the converged path-traced reference."""

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import X64  # noqa: E402

from pmastro import media, phase
from pmastro.camera import Perspective
from pmastro.integrators import PathTracer, SingleScattering
from pmastro.integrators._radiosity import VolumetricRadiosity, _box_hits, _fibonacci_directions
from pmastro.lights import EnvironmentLight, PointLight
from pmastro.render import render
from pmastro.scene import Scene

ROOT = Path(__file__).parents[2]
DATA = Path(__file__).parents[1] / "data"
BOX = [[-1.0] * 3, [1.0] * 3]


def cube_scene(sigma=2.0, albedo=0.9):
    m = media.Homogeneous(sigma, albedo, phase.Isotropic(), bounds=BOX)
    return Scene(m, PointLight([0.3, -0.2, 0.1], 10.0))


def small_cam(n=6):
    return Perspective([0, 0, 4.0], [0, 0, 0.0], [0, 1, 0], 30.0, n, n)


@pytest.mark.parametrize("n,sigma", [(6, 4.0)])
def test_form_factor_row_sums_equal_collision_probabilities(n, sigma):
    # energy conservation of the factors: sum_j G_ij sigma_t is the probability that a photon
    # emitted isotropically at the centre of cell i collides in the box; in a homogeneous cube
    # that is 1 - <exp(-sigma l(w))> over directions (l: distance to the box's boundary),
    # computed here independently with 20000 directions. The uncorrected midpoint rule misses
    # it by ~1e-2 (sigma h = 1); the near-field and kappa/transmittance corrections by < 2e-4.
    dt = jnp.float64 if X64 else jnp.float32
    box = jnp.asarray(BOX, dt)
    vr = VolumetricRadiosity(n)
    h, idx, c = vr._grid_geometry(box, n)
    st = jnp.full((n ** 3, 1), sigma, dt)
    fine = jnp.full(((2 * n) ** 3, 1), sigma, dt)
    G = jax.jit(lambda st, fine: vr._all_pairs(st, fine, h, idx, c, n, box))(st, fine)[0]
    rows = np.asarray(G.sum(1)) * sigma
    dirs = _fibonacci_directions(20000, dt)

    def exact(ci):
        _, t_out = _box_hits(dirs, (box[0] - ci)[None], (box[1] - ci)[None])
        return 1.0 - jnp.mean(jnp.exp(-sigma * t_out[0]))

    ref = np.asarray(jax.jit(jax.vmap(exact))(c))
    assert np.abs(rows - ref).max() < 3e-4, np.abs(rows - ref).max()


def test_low_albedo_limit_is_single_scattering():
    # multiple scattering is O(albedo^2) against O(albedo) for single scattering
    scene = cube_scene(albedo=1e-4)
    cam = small_cam(2)
    ss = render(scene, cam, SingleScattering(32))
    vr = render(scene, cam, VolumetricRadiosity(2, 32))
    frac = (vr - ss) / ss
    assert frac.min() > 0.0
    assert frac.max() < 1e-3, frac.max()


def test_matches_path_tracer_on_homogeneous_cube():
    # radiance along two fixed rays: radiosity (cells 4) within its own Richardson error
    # estimate (p = 1, |L_N - L_N/2|) plus 4 standard errors of the path tracer (8192 paths;
    # ~99.99 % two-sided); the multiple-scattering part exceeds that tolerance, so
    # dropping it fails
    scene = cube_scene()
    o = jnp.array([0.0, 0.0, 4.0])
    ds = jnp.array([[0.0, 0.0, -1.0], [0.1, 0.05, -1.0]])
    ds = ds / jnp.linalg.norm(ds, axis=1, keepdims=True)

    def vr_radiance(cells):
        vr = VolumetricRadiosity(cells, 64)
        prep = jax.jit(vr.prepare)(scene)
        return np.asarray(jax.jit(jax.vmap(lambda d: vr.radiance(scene, o, d, None, prep)))(
            ds))[:, 0]

    L4, L2 = vr_radiance(4), vr_radiance(2)
    ss = SingleScattering(64)
    L1 = np.asarray(jax.jit(jax.vmap(lambda d: ss.radiance(scene, o, d, None, None)))(ds))
    keys = jax.random.split(jax.random.key(3), 8192)
    pt = jax.jit(jax.vmap(lambda d: jax.vmap(lambda k: PathTracer(64).radiance(
        scene, o, d, k, None))(keys)))(ds)
    pt = np.asarray(pt)[..., 0]
    mean, se = pt.mean(1), pt.std(1, ddof=1) / np.sqrt(pt.shape[1])
    tol = np.abs(L4 - L2) + 4 * se
    assert np.all(np.abs(L4 - mean) < tol), (L4, L2, mean, se)
    assert np.all(L4 - L1[:, 0] > tol), (L4, L1, tol)


@pytest.mark.slow  # 20-95 s: keeps the default run under 15 min on 2 cores (README)
def test_coarse_to_fine_error_within_discretisation_error():
    # a smooth heterogeneous ball: the two-level scheme's departure from all pairs at the same
    # cells is smaller than the discretisation error that all pairs predict (N vs N/2)
    z, y, x = np.meshgrid(*[np.linspace(-1, 1, 16)] * 3, indexing="ij")
    dens = np.exp(-4 * (x ** 2 + y ** 2 + z ** 2)) + 0.3 * np.exp(-20 * ((x - 0.4) ** 2 + y ** 2
                                                                          + z ** 2))
    m = media.Grid(dens, BOX, sigma_t=6.0, albedo=0.9, phase=phase.Isotropic())
    scene, cam = Scene(m, PointLight([-0.2, 0.1, 0.0], 5.0)), small_cam()
    ss = render(scene, cam, SingleScattering(128))
    ap = render(scene, cam, VolumetricRadiosity(8, 128, coarse_to_fine=False))
    c2f = render(scene, cam, VolumetricRadiosity(8, 128, coarse_to_fine=True))
    ap4 = render(scene, cam, VolumetricRadiosity(4, 128))
    ms = np.linalg.norm(ap - ss)
    assert ms > 0.1 * np.linalg.norm(ap)                       # multiple scattering matters
    assert np.linalg.norm(c2f - ap) < np.linalg.norm(ap - ap4)


def test_solver_stops_by_its_rule():
    scene = cube_scene()
    vr = VolumetricRadiosity(4, tol=1e-5, max_iter=100)
    prep = jax.jit(vr.prepare)(scene)
    assert 1 < int(prep["iterations"]) < 100
    assert float(prep["residual"]) <= 1e-5


def test_bad_input_errors():
    with pytest.raises(ValueError, match="cells=1 must be >= 2"):
        VolumetricRadiosity(1)
    with pytest.raises(ValueError, match="subsamples=3 must be even"):
        VolumetricRadiosity(4, subsamples=3)
    with pytest.raises(ValueError, match=r"tol=2\.0 must be a float in \(0, 1\)"):
        VolumetricRadiosity(4, tol=2.0)
    with pytest.raises(ValueError, match="coarse_to_fine='yes'"):
        VolumetricRadiosity(4, coarse_to_fine="yes")
    with pytest.raises(ValueError, match="must be even for the coarse-to-fine"):
        VolumetricRadiosity(5, coarse_to_fine=True)
    with pytest.raises(ValueError, match="exceeds max_pairs"):
        VolumetricRadiosity(64)
    with pytest.raises(ValueError, match="all-pairs factors > max_pairs"):
        VolumetricRadiosity(20, coarse_to_fine=False)
    vr = VolumetricRadiosity(4)
    hg = media.Homogeneous(2.0, 0.8, phase.HenyeyGreenstein(0.5), bounds=BOX)
    with pytest.raises(TypeError, match="Isotropic phase function.*HenyeyGreenstein"):
        vr.check(Scene(hg, PointLight([0, 0, 0.0], 1.0)))
    unbounded = media.Homogeneous(2.0, 0.8, phase.Isotropic())
    with pytest.raises(TypeError, match="finite bounds"):
        vr.check(Scene(unbounded, PointLight([0, 0, 0.0], 1.0)))
    with pytest.raises(TypeError, match="needs a medium"):
        vr.check(Scene((), PointLight([0, 0, 0.0], 1.0)))
    iso = media.Homogeneous(2.0, 0.8, phase.Isotropic(), bounds=BOX)
    with pytest.raises(TypeError, match="environment lights"):
        vr.check(Scene(iso, (PointLight([0, 0, 0.0], 1.0), EnvironmentLight(1.0))))
    with pytest.raises(ValueError, match="needs cells >= 4"):
        VolumetricRadiosity(3).error_estimate(cube_scene(), small_cam())


def _shell():
    dens = np.load(ROOT / "models/nebulae/shell_density.npy")
    m = media.Grid(dens, BOX, sigma_t=8.0, albedo=0.8, phase=phase.Isotropic())
    scene = Scene(m, PointLight([0.0, 0.0, 0.0], 10.0))
    return scene, Perspective([0, 0, 4.0], [0, 0, 0.0], [0, 1, 0], 30.0, 32, 32)


def _reference():
    for p in (DATA / "render/shell_iso_multi_32.npz", Path("/work/refs/shell_iso_multi_32.npz")):
        if p.exists():
            z = np.load(p)
            return z["mean"], z["stderr"]
    pytest.skip("path-traced shell reference not available")


@pytest.mark.slow
def test_shell_agrees_with_path_tracer_within_predicted_error_and_converges():
    # must-show: on isotropic nebula-shell, |radiosity - PT| (rel L2, the reference's noise
    # removed in quadrature) <= the Richardson error radiosity predicts, at 8^3 and 16^3; and
    # the error falls with refinement 4^3 -> 8^3 -> 16^3 with a measured order > 0.7 (the
    # benchmark measures ~1.2 over 8..32).
    ref, stderr = _reference()
    scene, cam = _shell()
    nref = np.linalg.norm(ref)
    noise = np.linalg.norm(stderr) / nref
    imgs = {n: render(scene, cam, VolumetricRadiosity(n))[..., 0] for n in (4, 8, 16)}
    err = {n: np.sqrt(max((np.linalg.norm(im - ref) / nref) ** 2 - noise ** 2, 0.0))
           for n, im in imgs.items()}
    for n in (8, 16):
        pred = np.linalg.norm(imgs[n] - imgs[n // 2]) / np.linalg.norm(imgs[n])
        assert err[n] <= pred, (n, err[n], pred)
    assert err[4] > err[8] > err[16]
    order = np.polyfit(np.log([0.5, 0.25, 0.125]), np.log([err[4], err[8], err[16]]), 1)[0]
    assert order > 0.7, order
