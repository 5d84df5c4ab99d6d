"""Monte Carlo single scattering with a forced collision (SingleScatteringMC): unbiased against
the deterministic estimator on single rays, from tau = 1e-8 to 1e3, closed forms where the
estimator has no variance, and finite in float32."""

from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest
from conftest import X64  # noqa: E402
from one_ray import D, O
from one_ray import deterministic as _deterministic
from one_ray import samples as _samples

from pmastro import media, phase
from pmastro.integrators import PathTracer, SingleScatteringMC
from pmastro.lights import DirectionalLight, EnvironmentLight, PointLight
from pmastro.scene import Scene
from pmastro.transmittance import RayMarching

ROOT = Path(__file__).parents[2]
BOX = [[-1.0] * 3, [1.0] * 3]


def _homog(sigma_t, light):
    return Scene(media.Homogeneous(sigma_t, 0.8, phase.HenyeyGreenstein(0.5), bounds=BOX),
                 light)


@pytest.mark.skipif(not X64, reason="1e-216 radiances and z-tests at 5 sigma: float64")
@pytest.mark.parametrize("sigma_t", [2.0, 1e-8, 500.0])
@pytest.mark.parametrize("light", ["point-centre", "point-near-face", "directional"])
def test_unbiased_on_one_ray_from_thin_to_thick(sigma_t, light):
    # the deterministic reference (4096 nodes, exact optical depths) agrees with an independent
    # 800k-point numpy quadrature to 7 digits on the point-light rays
    # (benchmarks/scripts/ssmc_rays.py); 20000
    # samples, |z| < 5 (two-sided, 6e-7 per case)
    li = {"point-centre": PointLight([0, 0, 0.0], 10.0),
          "point-near-face": PointLight([0, 0, 0.9], 10.0),
          "directional": DirectionalLight([0.3, 0.5, 0.8], 1.0)}[light]
    scene = _homog(sigma_t, li)
    ref = _deterministic(scene, sampling="equiangular" if light != "directional" else "uniform")
    v = _samples(scene, SingleScatteringMC(), 20000) / ref  # relative: 1e-216 has no square
    se = v.std(ddof=1) / np.sqrt(v.size)
    assert np.all(np.isfinite(v)) and ref > 0
    assert abs(v.mean() - 1.0) < 5 * se, (v.mean(), se)
    # the forced collision: a relative error that stays small as tau -> 0 (the path tracer
    # scatters once per 1e8 samples at tau = 1e-8 and returns 0); at tau ~ 1e3 behind 1 of
    # optical depth to a star at the centre (5.9e-216) the tail is heavier: 0.061 measured
    assert se < (0.02 if sigma_t <= 2 else 0.1), se


@pytest.mark.skipif(not X64, reason="z-test at 5 sigma on 1e-8 values: float64")
def test_the_path_tracer_returns_zero_where_the_forced_collision_does_not():
    scene = _homog(1e-8, PointLight([0, 0, 0.0], 10.0))
    ref = _deterministic(scene, sampling="equiangular")
    assert np.all(_samples(scene, PathTracer(1), 2000) == 0.0)
    assert abs(_samples(scene, SingleScatteringMC(), 2000).mean() / ref - 1) < 0.1


@pytest.mark.skipif(not X64, reason="z-test at 5 sigma: float64")
@pytest.mark.parametrize("d", [D, np.array([0.3, -0.2, -4.0]) / np.linalg.norm([0.3, -0.2, -4.0])])
def test_unbiased_in_a_grid_with_an_empty_cavity(d):
    # nebula-shell (64^3, empty inside, the star at the centre): ratio-tracked camera and
    # shadow transmittances against the deterministic estimator with a fine shadow march; on
    # the second ray (through both walls, off the star) a name clash between the star's
    # position and the profile's cumulative optical depth had given 0.19 of the value
    dens = np.load(ROOT / "models/nebulae/shell_density.npy")
    scene = Scene(media.Grid(dens, BOX, sigma_t=8.0, albedo=0.8,
                             phase=phase.HenyeyGreenstein(0.6)), PointLight([0, 0, 0.0], 10.0))
    ref = _deterministic(scene, 2048, d=d, light_cache=None, shadow=RayMarching(1024))
    v = _samples(scene, SingleScatteringMC(), 40000, d=d)
    se = v.std(ddof=1) / np.sqrt(v.size)
    assert abs(v.mean() - ref) < 5 * se, (v.mean(), ref, se)
    assert se < 0.05 * ref


def test_emission_and_environment_in_closed_form():
    # homogeneous emitting slab of optical depth tau under an environment, no lights:
    # L = eps (1 - e^-tau) / sigma_t + e^-tau L_env. The truncated exponential at the exact
    # majorant has no variance here (weight eps (1 - e^-tau) / sigma_t on every sample)
    sig, eps, env = 1.5, 0.7, 0.3
    scene = Scene(media.Homogeneous(sig, emission=eps, bounds=BOX), EnvironmentLight(env))
    v = _samples(scene, SingleScatteringMC(), 64)
    dt = jnp.float64 if X64 else jnp.float32
    t0, t1 = scene.medium.segment(jnp.asarray(O, dt), jnp.asarray(D, dt), 1e30)
    tau = sig * float(t1 - t0)
    exact = eps * (-np.expm1(-tau)) / sig + np.exp(-tau) * env
    assert np.allclose(v, exact, rtol=1e-12 if X64 else 1e-5, atol=0), (v[:4], exact)


@pytest.mark.parametrize("sigma_t", [1e-8, 1e3])
def test_finite_in_the_precision_in_use(sigma_t):
    # float32 leg included: tau = 1e-8 (1 - e^-tau by expm1) and tau = 2e3 (the exponential's
    # tail underflows to a weight of 0, not NaN)
    for li in (PointLight([0, 0, 0.9], 10.0), DirectionalLight([0.3, 0.5, 0.8], 1.0)):
        v = _samples(_homog(sigma_t, li), SingleScatteringMC(), 256)
        assert np.all(np.isfinite(v)) and np.all(v >= 0)
        if sigma_t < 1:
            assert v.mean() > 0
