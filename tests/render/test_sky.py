"""Spherical-atmosphere sky against the plane-parallel solver, and the colour of sunsets."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import X64  # noqa: E402

from pmastro import planeparallel as pp
from pmastro import sky
from pmastro.integrators import PathTracer, SingleScattering
from pmastro.phase import mix
from pmastro.scene import Scene
from pmastro.transmittance import GaussLegendre

OBS = jnp.array([0.0, 0.0, sky.EARTH_RADIUS + 1.0])
SS = SingleScattering(128, sampling="adaptive", shadow=GaussLegendre(32))


def _layers(atm):
    """Plane-parallel layers (top first) with the exponential profiles integrated exactly."""
    z = np.concatenate([np.linspace(0, 10e3, 41), np.linspace(10e3, 100e3, 31)[1:]])
    taus, ssas, phs = [], [], []
    for z0, z1 in zip(z[::-1][1:], z[::-1][:-1], strict=True):
        tt, ts, comps, ws = 0.0, 0.0, [], []
        for k, sp in enumerate(atm.species):
            H, n0 = float(atm.scale_heights[k]), float(atm.surface_densities[k])
            t = float(np.asarray(sp.cross_section)[0]) * n0 * H * (np.exp(-z0 / H)
                                                                   - np.exp(-z1 / H))
            a = float(np.asarray(sp.albedo).ravel()[0])
            tt, ts = tt + t, ts + a * t
            comps.append(sp.phase)
            ws.append(a * t)
        taus.append(tt)
        ssas.append(ts / tt)
        phs.append(mix(tuple(comps), jnp.asarray(ws)))
    return pp.Layers(jnp.asarray(taus), jnp.asarray(ssas), phase=tuple(phs))


def test_zenith_sky_matches_plane_parallel_for_high_sun():
    if not X64:
        pytest.skip("the plane-parallel reference solve runs in float64")
    wl = [550.0]
    atm = sky.earth_atmosphere(wl)
    sza = 30.0
    scene = Scene(atm, sky.sun(wl, sza, irradiance=1.0), sky.planet(0.0), wavelengths_nm=wl)
    up = jnp.array([0.0, 0.0, 1.0])
    sol = pp.solve(_layers(atm), mu0=np.cos(np.radians(sza)), view_mu=[1.0],
                   view_dphi_deg=[0.0], nstr=16)
    # single scattering: exact in both geometries, curvature is negligible at the zenith
    ss = float(SS.radiance(scene, OBS, up, None, None)[0])
    assert abs(ss / float(sol.boa_down_I_single_scatter[0, 0]) - 1) < 5e-3
    # all orders = deterministic single scattering + path-traced orders >= 2 in the spherical
    # shell (the method pmastro uses for skies), against the solver, within 2 %
    keys = jax.random.split(jax.random.key(0), 20000)
    ms = PathTracer(100, min_order=2)
    L = np.asarray(jax.jit(jax.vmap(lambda k: ms.radiance(scene, OBS, up, k, None)))(keys))
    ref = float(sol.boa_down_diffuse_I[0, 0])
    total = ss + L[:, 0].mean()
    se = L[:, 0].std(ddof=1) / np.sqrt(L.shape[0])
    assert se < 0.006 * ref  # the 2 % check below is > 3 standard errors wide
    assert abs(total / ref - 1) < 0.02, (total, ref, se)


def test_horizon_red_blue_ratio_grows_as_the_sun_sets():
    wl = [450.0, 650.0]
    atm = sky.earth_atmosphere(wl)
    # the horizon sky 0.5 deg above the horizon, toward the sun, from a high sun to the sun
    # 0.5 deg below the horizon (single scattering; further into twilight the ratio toward
    # the sun turns over as only the upper atmosphere is still lit)
    el = np.radians(0.5)
    toward_sun = jnp.array([0.0, np.cos(el), np.sin(el)])
    ratios = []
    for sza in [40.0, 60.0, 75.0, 85.0, 88.0, 89.5, 90.0, 90.5]:
        scene = Scene(atm, sky.sun(wl, sza), sky.planet(0.1), wavelengths_nm=wl)
        L = np.asarray(SS.radiance(scene, OBS, toward_sun, None, None))
        assert np.all(np.isfinite(L)) and np.all(L > 0)
        ratios.append(L[1] / L[0])
    assert np.all(np.diff(ratios) > 0), ratios
    assert ratios[-1] > 10 * ratios[0]


_GRAZE = r"""
import json, sys
import jax
jax.config.update("jax_enable_x64", sys.argv[1] == "64")
import jax.numpy as jnp
import numpy as np
from pmastro import spec
from pmastro.geometry import intersect_sphere
job = spec.load("models/atmospheres/sunset.toml")
sc, integ, atm = job.scene, job.integrator, job.scene.medium
dt = jnp.float64 if sys.argv[1] == "64" else jnp.float32
# 801 points 85 m up, 0-2 km north of the camera, toward the sun 0.3 deg below the horizon:
# their shadow rays graze the planet, some within float32 rounding (~0.5 m at 6.4e6 m)
y = np.linspace(0.0, 2000.0, 801)
pts = jnp.asarray(np.stack([0.0 * y, y, 0.0 * y + 6371085.0], -1), dt)
d = jnp.asarray([0.0, 0.8, 0.6], dt)
light = sc.delta_lights[0]

def one(x):
    wi, _, dist = light.sample(x, None)
    # the atmosphere ends the shadow ray at its ground: before the ray's top-of-atmosphere exit
    ends = atm.segment(x, wi, jnp.asarray(1e30, dt))[1]
    ground = ends < intersect_sphere(x, wi, atm.center, atm.top_radius)[1]
    return integ._direct(sc, None, x, d), ground, integ._visible(sc, x, wi, dist)

v, ground, vis = jax.jit(jax.vmap(one))(pts)
print(json.dumps([np.asarray(v, float).tolist(), np.asarray(ground).tolist(),
                  np.asarray(vis).tolist()]))
"""


def _graze(bits):
    import json
    import os
    import pathlib
    import subprocess
    import sys

    env = dict(os.environ, JAX_ENABLE_X64="1" if bits == "64" else "0")
    r = subprocess.run([sys.executable, "-c", _GRAZE, bits], env=env, capture_output=True,
                       text=True, timeout=300, cwd=pathlib.Path(__file__).resolve().parents[2])
    assert r.returncode == 0, r.stderr[-3000:]
    v, ground, vis = json.loads(r.stdout.strip().splitlines()[-1])
    return np.asarray(v), np.asarray(ground), np.asarray(vis)


def test_float32_shadow_rays_grazing_the_planet_agree_with_float64():
    """The sunset spec's sun (0.3 deg below the horizon) seen from points 85 m up: their shadow
    rays graze the planet, which is both the surface and the atmosphere's ground. The surface's
    visibility test and the atmosphere's ground test must decide alike, so that a shadow ray is
    either blocked (0) or crosses the whole atmosphere (float64 here: tangent altitudes within a
    few metres, transmittance <= 1.2e-5). When the visibility test started 128 m along the ray
    (``ray_offset``), float32 let the light through with an optical depth cut at the ground, up
    to 0.034 (104 of 801 points off; the sunset render had isolated pixels 1e3x too bright)."""
    v32, ground32, vis32 = _graze("32")
    v64, _, vis64 = _graze("64")
    assert np.all(np.isfinite(v32))
    # every shadow ray the atmosphere ends at the ground is one the surface blocks
    assert not np.any(ground32 & vis32)
    # float32 may put a ray that grazes within its rounding on the other side of the planet's
    # edge, where the light is at most its grazing value, never more (measured: 6 of 801)
    assert np.mean(vis32 != vis64) <= 0.05
    assert v32.max() <= 1.001 * v64.max()
    # where both let the light through they agree to the rounding of positions 6.4e6 m from the
    # centre: ~0.5 m of altitude in float32 is 6e-5 of the 8 km scale height, times optical
    # depths up to ~30 along these rays, ~2e-3 of T (measured: at most 1.4e-3)
    both = vis32 & vis64
    err = np.abs(v32 - v64)[both].max(axis=1) / v64[both].max(axis=1)
    assert err.max() <= 5e-3, err.max()


@pytest.mark.skipif(not X64, reason="a float64 reference integral")
def test_surface_direct_light_counts_the_air_from_the_ground_up():
    """The sunlit ground of the orbit spec (sun 60 deg from the zenith at the pole): albedo /
    pi x F cos x exp(-tau), with tau the sun ray's optical depth from the ground itself, by a
    trapezoid over 200 000 points of the medium's own sigma_t. The shadow ray used to start
    128 m up (``ray_offset``): 3.9 % too bright here at 420 nm (0.01661 against 0.01599)."""
    from pmastro import spec
    from pmastro.geometry import intersect_sphere

    job = spec.load("models/atmospheres/orbit.toml")
    sc, integ, atm = job.scene, job.integrator, job.scene.medium
    x = jnp.asarray([0.0, 0.0, float(atm.planet_radius)])
    light = sc.delta_lights[0]
    wi, li, _ = light.sample(x, None)
    t_top = float(intersect_sphere(x, wi, atm.center, atm.top_radius)[1])
    t = np.linspace(0.0, t_top, 200_001)
    sig = np.asarray(jax.jit(jax.vmap(lambda s: sc.spectrum(atm.sigma_t(x + s * wi))))(
        jnp.asarray(t)))
    tau = np.sum(0.5 * (sig[1:] + sig[:-1]) * np.diff(t)[:, None], axis=0)
    alb = np.asarray(sc.spectrum(sc.surface.albedo_at(x)))
    cos = float(jnp.dot(sc.surface.normal(x), wi))
    assert abs(cos - 0.5) < 1e-9
    want = alb / np.pi * np.asarray(sc.spectrum(li)) * cos * np.exp(-tau)
    got = np.asarray(integ._surface(sc, x))
    np.testing.assert_allclose(got, want, rtol=1e-5)
