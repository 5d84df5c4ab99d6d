"""Volumetric photon mapping (k-NN march and beam radiance estimate).

The acceleration grid is checked against brute force (the same neighbours / the same beam sum
to rounding), photon powers against the exact albedo^k weights and the collision probability,
and the radiance against independent integrators: deterministic single scattering (a photon map
holding only first-scattering photons must converge to it) and the path tracer (all orders).
"""

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import rounding_rtol

from pmastro import media, phase
from pmastro.camera import Perspective
from pmastro.integrators import PathTracer, SingleScattering
from pmastro.integrators._photon import (
    PhotonMapBeam,
    PhotonMapKNN,
    Photons,
    build_grid,
    trace_photons,
)
from pmastro.lights import DirectionalLight, EnvironmentLight, PointLight
from pmastro.render import render
from pmastro.scene import Scene

ROOT = Path(__file__).resolve().parents[2]
BOX = [[-1.0] * 3, [1.0] * 3]


def _cube(sigma_t=2.0, albedo=0.9, g=None):
    ph = phase.Isotropic() if g is None else phase.HenyeyGreenstein(g)
    return media.Homogeneous(sigma_t=sigma_t, albedo=albedo, phase=ph, bounds=BOX)


def _cam(n):
    return Perspective([0, 0, 4.0], [0, 0, 0.0], [0, 1, 0], 30.0, n, n)


def _random_photons(n, seed=0):
    rng = np.random.default_rng(seed)
    # half uniform, half in a tight cluster (cells far above the chunk size)
    a = rng.uniform(-1, 1, (n // 2, 3))
    b = 0.3 + 0.03 * rng.standard_normal((n - n // 2, 3))
    pos = np.clip(np.concatenate([a, b]), -0.999, 0.999)
    d = rng.standard_normal((n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    power = rng.uniform(0.5, 1.5, (n, 1))
    valid = rng.uniform(size=n) < 0.9
    return pos, d, power, valid


def _as_seen(a):
    """``a`` rounded to the precision the kernels compute in (float32 in the float32 leg),
    back in float64: the brute-force references start from the same inputs."""
    return np.asarray(jnp.asarray(a)).astype(np.float64)


def test_knn_grid_matches_brute_force():
    pos, d, power, valid = _random_photons(3000)
    integ = PhotonMapKNN(10, k=12, max_radius=0.2, grid_cells=16, chunk=32)
    lo, hi = jnp.asarray(BOX[0]), jnp.asarray(BOX[1])
    grid = build_grid(jnp.asarray(pos), jnp.asarray(valid), lo, hi, 16, jnp.asarray(0.2), None)
    e = np.asarray(grid.entry)
    ph = Photons(jnp.asarray(pos[e]), jnp.asarray(d[e]), jnp.asarray(power[e]),
                 jnp.asarray(valid[e]), jnp.ones(len(e), jnp.int32))
    rng = np.random.default_rng(1)
    qs = np.concatenate([rng.uniform(-1, 1, (40, 3)), 0.3 + 0.05 * rng.standard_normal((10, 3))])
    idx, d2 = jax.vmap(lambda q: integ._neighbours(ph, grid, q))(jnp.asarray(qs))
    idx, d2 = np.asarray(idx), np.asarray(d2)
    pos, qs = _as_seen(pos), _as_seen(qs)  # brute force on the inputs in the precision used
    for q, ii, dd in zip(qs, idx, d2, strict=True):
        dist2 = np.sum((pos - q) ** 2, axis=1)
        dist2[~valid] = np.inf
        dist2[dist2 > 0.04] = np.inf
        want = np.sort(dist2)[:12]
        np.testing.assert_allclose(np.sort(dd), want, rtol=rounding_rtol())
        got = set(e[ii[ii >= 0]].tolist())
        assert got == set(np.flatnonzero(dist2 <= want[np.isfinite(want)].max()).tolist()
                          if np.isfinite(want).any() else [])


def test_beam_grid_matches_brute_force():
    """The DDA over the inflated grid counts every photon within r of the ray exactly once."""
    pos, d, power, valid = _random_photons(3000, seed=2)
    sig = 1.3
    m = _cube(sigma_t=sig, albedo=0.5)
    scene = Scene(m, PointLight([0.0, 0.0, 0.0], 1.0))
    r = 0.07
    integ = PhotonMapBeam(10, r, direct="photons", grid_cells=20, chunk=16)
    lo, hi = jnp.asarray(BOX[0]) - r, jnp.asarray(BOX[1]) + r
    ph = Photons(jnp.asarray(pos), jnp.asarray(d), jnp.asarray(power), jnp.asarray(valid),
                 jnp.ones(len(pos), jnp.int32))
    grid = build_grid(ph.position, ph.valid, lo, hi, 20, jnp.asarray(2 * r), jnp.asarray(r))
    rng = np.random.default_rng(3)
    origins, dirs = [], []
    for _ in range(30):
        o = rng.standard_normal(3)
        o = 3.0 * o / np.linalg.norm(o)
        if rng.uniform() < 0.7:
            tgt = rng.uniform(-0.8, 0.8, 3)
        else:  # through the dense cluster
            tgt = 0.3 + 0.02 * rng.standard_normal(3)
        v = tgt - o
        origins.append(o)
        dirs.append(v / np.linalg.norm(v))
    origins.append(np.array([-3.0, 0.95, 0.1]))  # grazing, along x near a face
    dirs.append(np.array([1.0, 0.0, 0.0]))
    L = jax.vmap(lambda o, w: integ.radiance(scene, o, w, None, (ph, grid, None)))(
        jnp.asarray(np.array(origins)), jnp.asarray(np.array(dirs)))
    pos, power = _as_seen(pos), _as_seen(power)
    origins, dirs = _as_seen(np.array(origins)), _as_seen(np.array(dirs))
    r, sig = float(_as_seen(r)), float(_as_seen(sig))
    for o, w, got in zip(origins, dirs, np.asarray(L)[:, 0], strict=True):
        rel = pos - o
        tp = rel @ w
        dist2 = np.sum(rel * rel, 1) - tp**2
        t0, t1 = [float(v) for v in m.segment(jnp.asarray(o), jnp.asarray(w), 1e30)]
        T = np.exp(-sig * np.clip(np.clip(tp, t0, t1) - t0, 0, None))
        sel = valid & (dist2 < r * r) & (tp >= 0)
        want = np.sum(power[sel, 0] * T[sel]) / (4 * np.pi) / (np.pi * r * r)
        assert sel.sum() > 0 or want == 0
        np.testing.assert_allclose(got, want, rtol=rounding_rtol(1e-10), atol=1e-300)


def _collision_probability(sigma_t):
    """P(first collision inside the cube) for a photon from its centre: quadrature over the
    sphere (Fibonacci directions) of 1 - exp(-sigma_t l(w)), l = distance to the faces."""
    n = 400_000
    i = np.arange(n) + 0.5
    z = 1 - 2 * i / n
    phi = np.pi * (1 + 5**0.5) * i
    s = np.sqrt(1 - z * z)
    w = np.stack([s * np.cos(phi), s * np.sin(phi), z], 1)
    ell = 1.0 / np.max(np.abs(w), axis=1)
    return float(np.mean(1 - np.exp(-sigma_t * ell)))


def test_photon_powers_are_albedo_powers_and_collisions_binomial():
    sig, alb, N, I0 = 1.5, 0.7, 20000, 2.0
    scene = Scene(_cube(sig, alb), PointLight([0.0, 0.0, 0.0], I0))
    ph = jax.jit(lambda s: trace_photons(s, N, 7, max_depth=6, rr_depth=4))(scene)
    P, depth, valid = np.asarray(ph.power)[:, 0], np.asarray(ph.depth), np.asarray(ph.valid)
    phi0 = 4 * np.pi * I0 / N
    for k in (1, 2, 3):  # before Russian roulette: deterministic weights
        sel = valid & (depth == k)
        np.testing.assert_allclose(P[sel], phi0 * alb**k, rtol=rounding_rtol())
    assert np.all(P[~valid] == 0)
    # number of photons with a first collision ~ Binomial(N, p): 4 sigma
    p = _collision_probability(sig)
    n1 = int(np.sum(valid & (depth == 1)))
    assert abs(n1 - N * p) < 4 * np.sqrt(N * p * (1 - p)), (n1, N * p)
    # total power over all orders (RR keeps it unbiased): compared with the exact
    # first-order part and a bound for the rest (mean weight * albedo per order)
    assert P[depth == 1].sum() == pytest.approx(4 * np.pi * I0 * alb * p, rel=4 * np.sqrt(
        (1 - p) / (N * p)))


def test_first_scattering_photons_converge_to_single_scattering():
    """A photon map of first-scattering photons only (max_depth=1, direct='photons') estimates
    single scattering: the error against deterministic quadrature falls as photons grow and the
    radius shrinks (both estimators), and the units agree: at 24000 photons the beam image sum
    over 4 seeds is within 5 standard errors of the 4-seed mean (t with 3 dof: ~1.5% false
    alarm) + 1% (kernel blur) of the quadrature. (k-NN sums are not checked here: balls that
    cross the cube's sharp faces count volume outside the medium, measured -4.6% at k=16.)"""
    scene = Scene(_cube(2.0, 0.9), PointLight([1.6, 0.3, 0.2], 1.0))  # outside: no 1/r^2 peak
    cam = _cam(4)
    ref = render(scene, cam, SingleScattering(256))[..., 0]  # same centre rays
    errs = {"beam": [], "knn": []}
    for n, r, k in ((1000, 0.3, 8), (24000, 0.12, 16)):
        for name, make in (("beam", lambda s, n=n, r=r: PhotonMapBeam(
                                n, r, max_depth=1, direct="photons", num_steps=32, seed=s)),
                           ("knn", lambda s, n=n, k=k: PhotonMapKNN(
                               n, k, max_radius=0.5, max_depth=1, direct="photons",
                               num_steps=16, grid_cells=8, seed=s))):
            img = render(scene, cam, make(0))[..., 0]
            if n == 24000 and name == "beam":
                imgs = [img] + [render(scene, cam, make(s))[..., 0] for s in (1, 2, 3)]
                img = np.mean(imgs, 0)
                sums = [im.sum() for im in imgs]
                sem = np.std(sums, ddof=1) / 2
                assert abs(np.mean(sums) - ref.sum()) < 5 * sem + 0.01 * ref.sum(), (
                    name, sums, ref.sum())
            errs[name].append(np.linalg.norm(img - ref) / np.linalg.norm(ref))
    # (per-pixel noise at 24000 photons: ~150 photons per beam, ~1/sqrt(150) = 8%, halved
    # by the 4-seed mean; k-NN: k = 16 neighbours per node, 64 nodes)
    for name, e in errs.items():
        assert e[1] < 0.6 * e[0], (name, e)
        assert e[1] < 0.15, (name, e)


def _all_orders_vs_path_tracer(n_pix, spp_pass, photons, pixels: bool):
    """Exact single scattering + photons from the 2nd event on vs the path tracer (all orders,
    4 passes, pass-to-pass standard errors): image sums within 4 PT sigma + 2% (kernel
    bias); with ``pixels`` the per-pixel rel L2 with the PT noise removed in quadrature below
    4%. Photon-map pixels average a 4 x 4 stratified footprint, the path tracer's a random
    one."""
    scene = Scene(_cube(2.0, 0.9, g=0.5), PointLight([1.6, 0.3, 0.2], 1.0))
    cam = _cam(n_pix)
    passes = [render(scene, cam, PathTracer(64), spp=spp_pass, key=jax.random.key(i))[..., 0]
              for i in range(4)]
    pt = np.mean(passes, 0)
    se = np.std([p.sum() for p in passes], ddof=1) / 2
    noise = np.linalg.norm(np.std(passes, 0, ddof=1) / 2) / np.linalg.norm(pt)
    steps = 64 if pixels else 24
    integs = [PhotonMapBeam(photons, 0.1, num_steps=steps, ss_steps=steps)]
    if not pixels:
        # (per pixel, k-NN balls that cross the cube's faces lose volume outside the medium:
        # measured -3.7% at 200k photons, k=32, concentrated at the lit front face)
        integs.append(PhotonMapKNN(photons, 32, max_radius=0.4, num_steps=steps // 2,
                                   ss_steps=steps, grid_cells=8))
    for integ in integs:
        img = render(scene, cam, integ, spp=16)[..., 0]
        name = type(integ).__name__
        assert abs(img.sum() - pt.sum()) < 4 * se + 0.02 * pt.sum(), (name, img.sum(),
                                                                        pt.sum(), se)
        if pixels:
            err = np.linalg.norm(img - pt) / np.linalg.norm(pt)
            assert np.sqrt(max(err**2 - noise**2, 0.0)) < 0.04, (name, err, noise)


@pytest.mark.slow
def test_all_orders_image_sum_matches_path_tracer():
    _all_orders_vs_path_tracer(2, 32, 12000, pixels=False)


@pytest.mark.slow
def test_all_orders_pixels_match_path_tracer():
    _all_orders_vs_path_tracer(8, 1024, 200000, pixels=True)


def test_deterministic_given_seed_and_directional_light():
    scene = Scene(_cube(1.0, 0.8), DirectionalLight([0.3, 1.0, 0.2], 1.0))
    trace = jax.jit(lambda s, seed: trace_photons(s, 500, seed, max_depth=3))
    a, b, c = trace(scene, 1), trace(scene, 1), trace(scene, 2)
    np.testing.assert_array_equal(np.asarray(a.position), np.asarray(b.position))
    assert not np.array_equal(np.asarray(a.position), np.asarray(c.position))
    # a directional light's photons carry E pi R^2 / N (R: half the bounds' diagonal)
    P = np.asarray(a.power)[np.asarray(a.valid) & (np.asarray(a.depth) == 1), 0]
    np.testing.assert_allclose(P, 0.8 * np.pi * (3**0.5 * 1.001) ** 2 / 500,
                               rtol=rounding_rtol())
    # they enter through the lit faces, travelling against to_sun (first event's direction)
    d = np.asarray(a.direction)[np.asarray(a.valid) & (np.asarray(a.depth) == 1)]
    to_sun = np.array([0.3, 1.0, 0.2]) / np.linalg.norm([0.3, 1.0, 0.2])
    np.testing.assert_allclose(d @ to_sun, -1.0, rtol=rounding_rtol())


def test_bad_inputs():
    with pytest.raises(ValueError, match=r"PhotonMapKNN.n_photons=0 must be an integer >= 1"):
        PhotonMapKNN(0)
    with pytest.raises(ValueError, match=r"PhotonMapKNN.k=1 must be an integer >= 2"):
        PhotonMapKNN(100, 1)
    with pytest.raises(ValueError, match=r"PhotonMapBeam.radius=-1.0 must be a positive"):
        PhotonMapBeam(100, -1.0)
    with pytest.raises(ValueError, match=r"PhotonMapBeam.radius=nan"):
        PhotonMapBeam(100, float("nan"))
    with pytest.raises(ValueError, match=r"PhotonMapBeam.direct='all'; allowed"):
        PhotonMapBeam(100, 0.1, direct="all")
    with pytest.raises(ValueError, match=r"max_depth=1 with direct='exact' stores nothing"):
        PhotonMapKNN(100, max_depth=1)
    with pytest.raises(ValueError, match=r"PhotonMapBeam.chunk=0"):
        PhotonMapBeam(100, 0.1, chunk=0)
    cam = _cam(2)
    integ = PhotonMapBeam(100, 0.1)
    em = media.Homogeneous(sigma_t=1.0, albedo=0.5, phase=phase.Isotropic(), emission=1.0,
                           bounds=BOX)
    with pytest.raises(TypeError, match="does not transport emission"):
        render(Scene(em, PointLight([0, 0, 0], 1.0)), cam, integ)
    with pytest.raises(TypeError, match="environment light"):
        render(Scene(_cube(), (PointLight([0, 0, 0], 1.0), EnvironmentLight(1.0))), cam, integ)
    with pytest.raises(TypeError, match="needs point or directional lights"):
        render(Scene(_cube(), ()), cam, integ)
    inf = media.Homogeneous(sigma_t=1.0, albedo=0.5, phase=phase.Isotropic())
    with pytest.raises(TypeError, match="finite bounds"):
        render(Scene(inf, PointLight([0, 0, 0], 1.0)), cam, integ)
    absorber = media.Homogeneous(sigma_t=1.0, bounds=BOX)
    if not absorber.scatters:
        with pytest.raises(TypeError, match="needs a scattering medium"):
            render(Scene(absorber, PointLight([0, 0, 0], 1.0)), cam, integ)


@pytest.mark.slow
def test_nebula_shell_matches_path_traced_reference():
    path = ROOT / "tests/data/render/shell_iso_multi_32.npz"
    if not path.exists():
        path = Path("/work/refs/shell_iso_multi_32.npz")
    if not path.exists():
        pytest.skip("shell_iso_multi_32.npz reference not available")
    with np.load(path) as z:  # read everything now (the file may be rewritten meanwhile)
        ref, stderr = z["mean"], z["stderr"]
    dens = np.load(ROOT / "models/nebulae/shell_density.npy")
    m = media.Grid(dens, BOX, sigma_t=8.0, albedo=0.8, phase=phase.Isotropic())
    scene = Scene(m, PointLight([0.0, 0.0, 0.0], 10.0))
    cam = _cam(32)
    img = render(scene, cam, PhotonMapBeam(262144, 0.03))[..., 0]
    err = np.linalg.norm(img - ref) / np.linalg.norm(ref)
    noise = np.linalg.norm(stderr) / np.linalg.norm(ref)
    assert np.sqrt(max(err**2 - noise**2, 0.0)) < 0.05, (err, noise)
