import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import X64  # noqa: E402

from pmastro import media, phase
from pmastro.transmittance import Exact, GaussLegendre, RayMarching

RTOL = 1e-10 if X64 else 1e-4


def ray(o, d):
    d = np.asarray(d, float)
    return jnp.asarray(o, float), jnp.asarray(d / np.linalg.norm(d))


def test_grid_cell_centred_trilinear_and_clamp():
    rng = np.random.default_rng(0)
    d = rng.random((4, 5, 6))  # [z, y, x]
    g = media.Grid(d, [[-1, -1, -1], [1, 1, 1]], sigma_t=2.0)
    # voxel centres reproduce the samples
    for iz, iy, ix in [(0, 0, 0), (3, 4, 5), (1, 2, 3)]:
        x = jnp.array([-1 + (ix + 0.5) * 2 / 6, -1 + (iy + 0.5) * 2 / 5, -1 + (iz + 0.5) * 2 / 4])
        np.testing.assert_allclose(g.density_at(x), d[iz, iy, ix], rtol=RTOL)
        np.testing.assert_allclose(g.sigma_t(x), [2 * d[iz, iy, ix]], rtol=RTOL)
    # midpoint between two x-neighbours is their mean
    x = jnp.array([-1 + 2.0 * 2 / 6, -1 + 2.5 * 2 / 5, -1 + 1.5 * 2 / 4])
    np.testing.assert_allclose(g.density_at(x), 0.5 * (d[1, 2, 1] + d[1, 2, 2]), rtol=RTOL)
    # clamped in the half-voxel band at a face, zero outside the box
    x = jnp.array([-0.999, -1 + 2.5 * 2 / 5, -1 + 1.5 * 2 / 4])
    np.testing.assert_allclose(g.density_at(x), d[1, 2, 0], rtol=RTOL)
    assert float(g.density_at(jnp.array([1.01, 0.0, 0.0]))) == 0.0


def test_grid_majorant_bounds_density_along_rays():
    rng = np.random.default_rng(1)
    d = rng.random((16, 16, 16)) ** 4
    g = media.Grid(d, [[-1, -1, -1], [1, 1, 1]], sigma_t=3.0, majorant_block=4)
    for _ in range(20):
        o = jnp.asarray(rng.normal(size=3) * 3)
        di = -o + jnp.asarray(rng.normal(size=3) * 0.5)
        di = di / jnp.linalg.norm(di)
        t0, t1 = g.segment(o, di, 100.0)
        t = t0
        n_pieces = 0
        while float(t) < float(t1) and n_pieces < 100:
            maj, mino, tn = g.majorant_at(o, di, t, t1)
            assert float(tn) > float(t)
            ts = jnp.linspace(t, jnp.minimum(tn, t1), 50)
            sig = jax.vmap(lambda s, o=o, di=di: g.sigma_t(o + s * di))(ts)[:, 0]
            assert np.all(np.asarray(sig) <= float(maj[0]) * (1 + 1e-6) + 1e-12)
            assert np.all(np.asarray(sig) >= float(mino[0]) * (1 - 1e-6) - 1e-12)
            t = tn
            n_pieces += 1
        assert n_pieces < 100


@pytest.mark.parametrize(
    "medium",
    [
        media.SphericalShell(0.6, 0.1, 2.0, sigma_t=1.0),
        media.EllipsoidalShell([0.5, 0.7, 0.4], 0.1, 1.5, sigma_t=1.0, orientation=[0.3, 0.9, 0.2]),
        media.BipolarNebula(0.3, 0.8, 0.08, 1.0, sigma_t=1.0, orientation=[0.1, 1.0, 0.0]),
        media.Particles([[0.1, 0.2, 0.0], [-0.3, 0.0, 0.2]], [0.1, 0.2], [1.0, 2.0], sigma_t=0.5),
        media.ExponentialAtmosphere(
            [
                __import__("pmastro").optics.Species(cross_section=1e-5, albedo=1.0,
                                                     phase=phase.Isotropic()),
                __import__("pmastro").optics.Species(cross_section=3e-6, albedo=0.9,
                                                     phase=phase.HenyeyGreenstein(0.7)),
            ],
            [1.0, 0.5], [8000.0, 1200.0],
        ),
    ],
    ids=["shell", "ellipsoid", "bipolar", "particles", "atmosphere"],
)
def test_analytic_majorant_bounds(medium):
    rng = np.random.default_rng(2)
    scale = 6.4e6 if isinstance(medium, media.ExponentialAtmosphere) else 1.0
    for _ in range(20):
        if scale > 1:
            o = jnp.array([0.0, 0.0, 6.371e6 + rng.uniform(0, 5e4)])
            di = jnp.asarray(rng.normal(size=3))
        else:
            o = jnp.asarray(rng.normal(size=3) * 2)
            di = -o + jnp.asarray(rng.normal(size=3) * 0.3)
        di = di / jnp.linalg.norm(di)
        t0, t1 = medium.segment(o, di, 1e9)
        maj, mino, tn = medium.majorant_at(o, di, t0, t1)
        assert float(t0) < float(tn) <= float(t1) or float(t1) == float(t0)
        ts = jnp.linspace(t0, tn, 400)
        sig = jax.vmap(lambda s, o=o, di=di: medium.sigma_t(o + s * di))(ts)
        # float32: the bound and the field round differently (relative ~1e-5 observed)
        rel = 1e-6 if X64 else 1e-4
        assert np.all(np.asarray(sig) <= np.asarray(maj) * (1 + rel) + 1e-300)
        assert np.all(np.asarray(sig) >= np.asarray(mino) * (1 - rel) - 1e-300)


def test_particles_exact_optical_depth_matches_quadrature():
    p = media.Particles([[0.1, 0.2, 0.0], [-0.3, 0.0, 0.2]], [0.1, 0.2], [1.0, 2.0],
                        sigma_t=0.5)
    o, d = ray([-2.0, 0.1, 0.05], [1.0, 0.05, 0.02])
    tau_exact, _ = Exact().optical_depth(p, o, d, 10.0)
    tau_q, _ = GaussLegendre(256).optical_depth(p, o, d, 10.0)
    np.testing.assert_allclose(tau_exact, tau_q, rtol=1e-9 if X64 else 1e-4)


def test_particle_mass_is_sum_of_weights():
    # integral over a big box of the density = sum of weights (normalised kernels)
    p = media.Particles([[0.0, 0.0, 0.0]], [0.2], [3.0], sigma_t=1.0)
    # column through the centre = w / (2 pi s^2)
    o, d = ray([-5.0, 0.0, 0.0], [1, 0, 0])
    col = p.column_density(o, d, 0.0, 10.0)
    np.testing.assert_allclose(col, 3.0 / (2 * np.pi * 0.04), rtol=1e-9 if X64 else 1e-5)


def test_layered_exact_optical_depth_slant_and_horizontal():
    sp = __import__("pmastro").optics.Species(cross_section=1.0)
    lay = media.LayeredAtmosphere(sp, [0.0, 1.0, 3.0], [[0.2], [0.05]])
    mu = 0.3
    o, d = ray([0.0, 0.0, 3.0], [np.sqrt(1 - mu**2), 0.0, -mu])
    tau, _ = Exact().optical_depth(lay, o, d, 1e6)
    np.testing.assert_allclose(tau, [(0.2 * 1 + 0.05 * 2) / mu], rtol=RTOL)
    o, d = ray([0.0, 0.0, 0.5], [1.0, 0.0, 0.0])
    tau, _ = Exact().optical_depth(lay, o, d, 7.0)
    np.testing.assert_allclose(tau, [0.2 * 7.0], rtol=RTOL)


def test_exponential_atmosphere_vertical_optical_depth():
    sp = __import__("pmastro").optics.Species(cross_section=2e-5)
    atm = media.ExponentialAtmosphere(sp, 1.0, 8000.0, top_altitude=1e5)
    o = jnp.array([0.0, 0.0, 6.371e6])
    d = jnp.array([0.0, 0.0, 1.0])
    tau, _ = GaussLegendre(64).optical_depth(atm, o, d, 1e7)
    np.testing.assert_allclose(tau, [2e-5 * 8000 * (1 - np.exp(-1e5 / 8000))], rtol=1e-8 if X64
                               else 1e-4)


def test_exponential_atmosphere_ray_leaving_the_ground_in_float32_stays_whole():
    """Rays that start on the ground (rounded to float32, 0.5 m at 6.4e6 m: some points land
    just inside the planet) and rise toward the sky cross the whole atmosphere: the ground test
    of ``segment`` ignores a ray that does not approach the centre. The ground's sunlight is
    computed along such rays (SingleScattering starts them at the ground itself)."""
    sp = __import__("pmastro").optics.Species(cross_section=2e-5)
    atm = media.ExponentialAtmosphere(sp, 1.0, 8000.0, top_altitude=1e5)
    atm32 = jax.tree_util.tree_map(
        lambda a: a.astype(jnp.float32) if jnp.issubdtype(a.dtype, jnp.floating) else a, atm)
    rng = np.random.default_rng(3)
    n = rng.normal(size=(400, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    x = (6.371e6 * n).astype(np.float32)
    t = rng.normal(size=(400, 3))
    t -= np.sum(t * n, axis=1, keepdims=True) * n
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    elev = np.radians(rng.uniform(1.0, 80.0, 400))[:, None]
    d = (np.cos(elev) * t + np.sin(elev) * n).astype(np.float32)
    inside = np.linalg.norm(x.astype(np.float64), axis=1) < 6.371e6
    assert inside.any() and (~inside).any()  # float32 rounding puts points on both sides
    t0, t1 = jax.vmap(lambda o, w: atm32.segment(o, w, jnp.float32(1e30)))(x, d)
    # the exit through the top, in float64
    r, mu = 6.371e6, np.sin(elev[:, 0])
    top = -r * mu + np.sqrt((r * mu) ** 2 + (6.471e6 ** 2 - r ** 2))
    np.testing.assert_allclose(np.asarray(t1 - t0, np.float64), top, rtol=1e-5)


def test_sum_adds_coefficients_and_mixes_phase():
    a = media.Homogeneous(1.0, 0.5, phase.HenyeyGreenstein(0.8))
    b = media.Homogeneous(2.0, 1.0, phase.Isotropic())
    s = media.Sum(a, b)
    x = jnp.zeros(3)
    np.testing.assert_allclose(s.sigma_t(x), [3.0])
    np.testing.assert_allclose(s.sigma_s(x), [2.5])
    p = s.phase_at(x)
    mu = jnp.asarray(0.3)
    expect = (0.5 * phase.HenyeyGreenstein(0.8).eval(mu) + 2.0 / (4 * np.pi)) / 2.5
    np.testing.assert_allclose(np.ravel(p.eval(mu))[0], expect, rtol=RTOL)
    assert s.has_exact_optical_depth


def test_sum_majorant_pieces():
    g = media.Grid(np.ones((4, 4, 4)), [[-1, -1, -1], [1, 1, 1]], sigma_t=1.0, majorant_block=2)
    h = media.Homogeneous(0.5, bounds=[[-3, -3, -3], [3, 3, 3]])
    s = media.Sum(g, h)
    o, d = ray([-5.0, 0.1, 0.1], [1, 0, 0])
    t0, t1 = s.segment(o, d, 100.0)
    np.testing.assert_allclose([t0, t1], [2.0, 8.0])
    maj, _, tn = s.majorant_at(o, d, t0, t1)
    np.testing.assert_allclose(maj, [0.5])
    np.testing.assert_allclose(tn, 4.0)
    maj, _, tn = s.majorant_at(o, d, jnp.asarray(4.0), t1)
    np.testing.assert_allclose(maj, [1.5])


def test_ray_marching_segment_only():
    h = media.Homogeneous(0.7, bounds=[[0, 0, 0], [1, 1, 1]])
    o, d = ray([-1.0, 0.5, 0.5], [1, 0, 0])
    tau, _ = RayMarching(4).optical_depth(h, o, d, 10.0)
    np.testing.assert_allclose(tau, [0.7], rtol=RTOL)
