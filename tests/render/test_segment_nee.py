"""The path tracer's next-event estimation along each flight (``PathTracer(nee="segment")``):
unbiased against the deterministic single-scattering estimator and against the vertex form on
single rays (z-tests), orders split by ``min_order`` add up, the variance near a star inside
the medium falls, and the values stay finite from tau = 1e-8 to 1e3 in the precision in use."""

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import X64  # noqa: E402
from one_ray import O
from one_ray import deterministic as _deterministic
from one_ray import samples as _samples

from pmastro import media, phase
from pmastro.integrators import PathTracer
from pmastro.lights import DirectionalLight, PointLight
from pmastro.scene import Scene

ROOT = Path(__file__).parents[2]
BOX = [[-1.0] * 3, [1.0] * 3]
# a ray passing 0.03 from a star at the centre
D_NEAR = np.array([-0.02, -0.005, -4.0]) / np.linalg.norm([-0.02, -0.005, -4.0])
LIGHTS = {"point-centre": PointLight([0, 0, 0.0], 10.0),
          "point-outside": PointLight([0.3, -0.2, 1.6], 10.0),
          "directional": DirectionalLight([0.3, 0.5, 0.8], 1.0)}


def _homog(sigma_t, light, g=0.5):
    return Scene(media.Homogeneous(sigma_t, 0.8, phase.HenyeyGreenstein(g), bounds=BOX),
                 LIGHTS[light])


def _z(a, b):
    """Two-sample z of the means of independent sample arrays."""
    se = np.sqrt(a.var(ddof=1) / a.size + b.var(ddof=1) / b.size)
    return (a.mean() - b.mean()) / se, se


@pytest.mark.skipif(not X64, reason="z-tests at 5 sigma on 1e-8 values: float64")
@pytest.mark.parametrize("sigma_t,light", [(2.0, "point-centre"), (2.0, "directional"),
                                           (1e-8, "point-centre"), (500.0, "point-outside")])
def test_single_scattering_along_flights_is_unbiased(sigma_t, light):
    # max_bounces = 1: the camera flight's forced point alone; against the deterministic
    # estimator (4096 nodes, exact optical depths); 20000 samples, |z| < 5 (6e-7 per case).
    # At tau = 1e-8 the vertex form scatters once in 1e8 samples and returns 0; this does not
    scene = _homog(sigma_t, light)
    ref = _deterministic(scene, sampling="equiangular" if light != "directional" else "uniform")
    v = _samples(scene, PathTracer(1, nee="segment"), 20000) / ref
    se = v.std(ddof=1) / np.sqrt(v.size)
    assert np.all(np.isfinite(v)) and ref > 0
    assert abs(v.mean() - 1.0) < 5 * se, (v.mean(), se)
    assert se < (0.02 if sigma_t <= 2 else 0.1), se


@pytest.mark.skipif(not X64, reason="z-tests at 5 sigma: float64")
@pytest.mark.parametrize("light", ["point-outside", "directional"])
@pytest.mark.parametrize("medium", ["homogeneous", "grid"])
def test_all_orders_agree_with_the_vertex_form(light, medium):
    # lights where the vertex form has finite variance (outside the medium, or at infinity):
    # the two unbiased estimators of every order agree, |z| < 5 on 20000 samples each. The grid
    # is nebula-shell (ratio-tracked transmittances, null collisions)
    if medium == "grid":
        dens = np.load(ROOT / "models/nebulae/shell_density.npy")
        scene = Scene(media.Grid(dens, BOX, sigma_t=8.0, albedo=0.8,
                                 phase=phase.HenyeyGreenstein(0.6)), LIGHTS[light])
    else:
        scene = _homog(2.0, light)
    seg = _samples(scene, PathTracer(64, nee="segment"), 20000, seed=3)
    vtx = _samples(scene, PathTracer(64), 20000, seed=4)
    z, se = _z(seg, vtx)
    assert abs(z) < 5, (seg.mean(), vtx.mean(), se)
    # and there is multiple scattering to agree on: more than single scattering alone
    ss = _samples(scene, PathTracer(1, nee="segment"), 20000, seed=5)
    assert seg.mean() - ss.mean() > 5 * np.sqrt(seg.var() / seg.size + ss.var() / ss.size)


@pytest.mark.skipif(not X64, reason="z-test at 5 sigma: float64")
def test_orders_split_by_min_order_add_up():
    # star at the centre: deterministic single scattering + the flights' estimate of orders
    # >= 2 (min_order = 2) = all orders along flights, |z| < 5
    scene = _homog(2.0, "point-centre", g=0.0)
    ss = _deterministic(scene, sampling="equiangular")
    hi = _samples(scene, PathTracer(64, nee="segment", min_order=2), 20000, seed=6)
    full = _samples(scene, PathTracer(64, nee="segment"), 20000, seed=7)
    z, se = _z(hi + ss, full)
    assert abs(z) < 5, (hi.mean() + ss, full.mean(), se)


@pytest.mark.skipif(not X64, reason="variance comparison on float64 samples")
def test_flights_tame_the_variance_near_a_star_inside():
    # star at the centre of the cube, orders >= 2, 64 rays across it (1000 samples each): at
    # vertices the direct light ~ 1 / r^2 has infinite variance (vertices of bounded density
    # near the star); along flights drawn partly toward the star it is ~ 1 / r, of finite
    # variance (docstring of PathTracer). Relative L2 of the rays' standard errors: 0.45 of the
    # vertex form's here (float64, these seeds), 0.53-0.75 over three other seed pairs (float32,
    # 500 samples); required below 0.85, with the means agreeing (|z| < 5, pooled over rays)
    scene = _homog(2.0, "point-centre", g=0.0)
    xs = np.linspace(-0.9, 0.9, 8)
    ends = np.array([[x, y, 0.0] for x in xs for y in xs]) + [0.013, 0.007, 0.0]
    dirs = (ends - O) / np.linalg.norm(ends - O, axis=1, keepdims=True)

    def run(integ, seed, n=1000):
        o = jnp.asarray(O)
        f = jax.jit(jax.vmap(jax.vmap(lambda d, k: integ.radiance(scene, o, d, k, None)[0],
                                      in_axes=(None, 0))))
        v = np.asarray(f(jnp.asarray(dirs), jax.random.split(jax.random.key(seed), (64, n))))
        return v.mean(1), v.std(1, ddof=1) / np.sqrt(n)

    m_s, se_s = run(PathTracer(64, nee="segment", min_order=2), 11)
    m_v, se_v = run(PathTracer(64, min_order=2), 12)
    noise_s = np.linalg.norm(se_s) / np.linalg.norm(m_s)
    noise_v = np.linalg.norm(se_v) / np.linalg.norm(m_v)
    assert noise_s < 0.85 * noise_v, (noise_s, noise_v)
    z = np.sum(m_s - m_v) / np.sqrt(np.sum(se_s**2 + se_v**2))
    assert abs(z) < 5, z


@pytest.mark.parametrize("sigma_t", [1e-8, 1e3])
def test_finite_in_the_precision_in_use(sigma_t):
    for light in ("point-centre", "directional"):
        v = _samples(_homog(sigma_t, light), PathTracer(8, nee="segment"), 256)
        assert np.all(np.isfinite(v)) and np.all(v >= 0)
        if sigma_t < 1:
            assert v.mean() > 0


def test_an_unknown_nee_is_refused_by_name():
    with pytest.raises(ValueError, match=r"PathTracer.nee='edge' is not allowed: 'vertex'"):
        PathTracer(8, nee="edge")
    with pytest.raises(ValueError, match=r"PathTracer.profile_cells=0 must be an integer"):
        PathTracer(8, nee="segment", profile_cells=0)
