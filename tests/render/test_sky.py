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
