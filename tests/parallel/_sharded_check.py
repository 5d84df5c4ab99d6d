"""Run in a subprocess with XLA_FLAGS=--xla_force_host_platform_device_count=4 (see
test_sharding.py): sharded results must equal single-device ones."""

import sys

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from pmastro import media, phase  # noqa: E402
from pmastro.camera import Orthographic  # noqa: E402
from pmastro.integrators import PathTracer, SingleScattering  # noqa: E402
from pmastro.lights import PointLight  # noqa: E402
from pmastro.parallel import sharded_map  # noqa: E402
from pmastro.planeparallel import Atmosphere, solve  # noqa: E402
from pmastro.render import render  # noqa: E402
from pmastro.scene import Scene  # noqa: E402

assert len(jax.devices()) == 4, jax.devices()
which = sys.argv[1]

if which == "render":
    dens = np.load(sys.argv[2])[::4, ::4, ::4]  # 32^3: small and quick
    grid = media.Grid(dens, [[-1] * 3, [1] * 3], sigma_t=6.0, albedo=0.8,
                      phase=phase.HenyeyGreenstein(0.5))
    scene = Scene(grid, PointLight([0.0, 0.0, 0.0], 10.0))
    cam = Orthographic([0, 0, 4], [0, 0, 0], [0, 1, 0], extent=2.2, width=12, height=10)
    key = jax.random.key(7)
    # deterministic: bitwise
    ss = SingleScattering(16)
    one = render(scene, cam, ss, spp=4, key=key, rows_per_batch=3)
    for nd in (4, 3):
        got = render(scene, cam, ss, spp=4, key=key, rows_per_batch=3, devices=nd)
        assert np.array_equal(one, got), ("single scattering", nd, np.max(np.abs(one - got)))
    assert np.all(np.isfinite(one)) and np.max(one) > 0
    # Monte Carlo: the same samples on every device layout. The sharded program is a separate
    # XLA compilation whose fusions may round differently (seen: 8.9e-16 absolute), so the bar
    # is rounding level, 1e-12 of the peak -- a different sample set differs by ~1e-2.
    pt = PathTracer(max_bounces=3)
    one = render(scene, cam, pt, spp=4, key=key, rows_per_batch=3, passes=2)
    other = render(scene, cam, pt, spp=4, key=jax.random.key(8), rows_per_batch=3, passes=2)
    tol = 1e-12 * np.max(one)
    assert np.max(np.abs(one - other)) > 1e6 * tol  # the check can tell samples apart
    for nd in (4, 3):
        got = render(scene, cam, pt, spp=4, key=key, rows_per_batch=3, passes=2, devices=nd)
        assert np.max(np.abs(one - got)) <= tol, ("path tracer", nd, np.max(np.abs(one - got)))
elif which == "planeparallel":
    n = 7  # not a multiple of 4: exercises the padding
    each = [Atmosphere(aod_550=0.05 + 0.1 * i, n_layers=10).layers(450.0 + 30.0 * i)
            for i in range(n)]
    cols = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *each)
    mu0 = jnp.linspace(0.3, 0.9, n)

    def f(lay, m, corrections=False):
        s = solve(lay, mu0=m, view_mu=jnp.array([0.4, 1.0]), view_dphi_deg=jnp.array([0.0, 90.0]),
                  albedo=0.1, nstr=8, corrections=corrections)
        return s.toa_up_reflectance, s.T_mu0_total, s.path_reflectance, s.S_bottom

    def f_corr(lay, m):
        return f(lay, m, True)

    for fn, exact, layouts in ((f, True, ((4, 1), (3, 1), (4, 2), (1, 2))),
                               (f_corr, False, ((4, 1),))):
        one = sharded_map(fn, cols, mu0, devices=1)
        for nd, chunk in layouts:
            got = sharded_map(fn, cols, mu0, devices=nd, chunk=chunk)
            ref = one if chunk == 1 else sharded_map(fn, cols, mu0, devices=1, chunk=chunk)
            for a, b in zip(ref, got, strict=True):
                assert a.shape == b.shape == (n,) + a.shape[1:], (a.shape, b.shape)
                assert np.all(np.isfinite(a)) and np.ptp(a) > 0
                if exact:
                    assert np.array_equal(a, b), (nd, chunk, np.max(np.abs(a - b)))
                else:
                    # the TMS/IMS corrections evaluate pow/exp in fusions that XLA compiles
                    # differently in the partitioned program: 1 ulp (seen 5.6e-17 on 0.1)
                    np.testing.assert_allclose(a, b, rtol=1e-14, atol=1e-17)
        # and the same numbers as the plain vmapped solve, to rounding
        plain = jax.jit(jax.vmap(fn))(cols, mu0)
        for a, b in zip(plain, one, strict=True):
            np.testing.assert_allclose(np.asarray(a), b, rtol=1e-9, atol=1e-13)
print("OK", which)
