"""Fisheye rim pixels: their footprint is partly outside the image circle (radiance 0 there by
definition), and the renderer weights them by the exact covered fraction."""

import jax.numpy as jnp
import numpy as np
import pytest
from conftest import X64  # noqa: E402

from pmastro import media
from pmastro.camera import Fisheye
from pmastro.integrators import EmissionAbsorption
from pmastro.render import render
from pmastro.scene import Scene


def _brute(cam, n=400):
    """Covered fraction of every pixel from an n x n midpoint grid per pixel (NumPy)."""
    W, H = cam.width, cam.height
    s = (np.arange(n) + 0.5) / n
    out = np.zeros((H, W))
    for r in range(H):
        for c in range(W):
            x = 2 * (c + s) / W - 1
            y = (1 - 2 * (r + s) / H) * H / W
            out[r, c] = np.mean(x[None, :] ** 2 + y[:, None] ** 2 <= 1.0)
    return out


def _exact(cam):
    return np.array([[float(cam.coverage(r, c)) for c in range(cam.width)]
                     for r in range(cam.height)])


@pytest.mark.parametrize("wh", [(12, 16), (16, 12), (7, 7)])
def test_coverage_is_exact(wh):
    cam = Fisheye([0, 0, 0.0], width=wh[0], height=wh[1])
    cov = _exact(cam)
    # a 400 x 400 grid resolves a rim pixel's area to ~1 / 400 of it
    np.testing.assert_allclose(cov, _brute(cam), atol=4e-3)
    # the covered film area is the disk's inside the frame, in closed form
    a = min(1.0, cam.height / cam.width)  # the frame's half-height
    disk = 2 * (a * np.sqrt(1 - a * a) + np.arcsin(a))  # area of |y| <= a inside the disk
    assert abs(cov.sum() * (2 / cam.width) ** 2 - disk) < (1e-12 if X64 else 1e-5)
    assert cov.min() >= 0.0 and cov.max() <= 1.0
    np.testing.assert_allclose(cov[cam.height // 2 - 1:cam.height // 2 + 1,
                                   cam.width // 2 - 1:cam.width // 2 + 1], 1.0, rtol=1e-12)


@pytest.mark.parametrize("spp", [1, 16])
def test_rim_pixels_are_their_covered_fraction(spp):
    # the same radiance on every ray (an optically thick emitting medium all around the
    # camera): each pixel is coverage x that radiance at any sub-pixel count, where the old
    # sampled coverage was off by up to half a pixel at 1 spp
    eps, sig = 3.0, 50.0
    m = media.Homogeneous(sig, emission=eps, bounds=[[-10, -10, -10], [10, 10, 10.0]])
    cam = Fisheye([0, 0, 0.0], width=10, height=10)
    img = np.asarray(render(Scene(m), cam, EmissionAbsorption(4), spp=spp))[..., 0]
    np.testing.assert_allclose(img, eps / sig * _exact(cam), rtol=1e-9 if X64 else 1e-5,
                               atol=1e-12 if X64 else 1e-7)  # float32: 3e-7 of cover at a
    # pixel the circle only touches (corner on the rim)


def test_rays_outside_the_circle_stay_on_its_rim():
    cam = Fisheye([0, 0, 0.0], fov_deg=180.0, width=8, height=8)
    _, d, valid = cam.ray(jnp.asarray(0.0), jnp.asarray(0.0))  # image corner
    assert not bool(valid)
    assert abs(float(d[2])) < 1e-7  # on the horizon, not below it


def _film(cam, row, col, a, b):
    return (2 * (col + a) / cam.width - 1, (1 - 2 * (row + b) / cam.height) * cam.height
            / cam.width)


def _f(x, y):  # smooth, steep toward the rim, as sky radiance toward the horizon
    return np.exp(3.0 * x - 2.0 * y) / (1.05 - 0.5 * (x * x + y * y))


def _exact_integral(cam, row, col, m=24):
    """Mean of _f over the valid part of pixel (row, col) times its coverage, by Gauss-Legendre
    on pieces split where the circle crosses the pixel's edges (independent of the camera's
    rule): outer coordinate x, inner the exact chord in y, or the transpose where the rim is
    steep in x (the chord lengths are smooth inside each piece)."""
    g, gw = np.polynomial.legendre.leggauss(m)
    h = 2 / cam.width
    x0 = 2 * col / cam.width - 1
    y1 = (1 - 2 * row / cam.height) * cam.height / cam.width
    xc, yc = x0 + h / 2, y1 - h / 2
    swap = abs(xc) > abs(yc)  # integrate y outside, x inside

    def f(u, v):
        return _f(v, u) if swap else _f(u, v)

    lo_u, hi_u, lo_v, hi_v = (y1 - h, y1, x0, x0 + h) if swap else (x0, x0 + h, y1 - h, y1)
    br = [lo_u, hi_u] + [sg * np.sqrt(max(1 - v * v, 0.0)) for v in (lo_v, hi_v)
                         for sg in (-1, 1)]
    br = np.unique(np.clip(br, lo_u, hi_u))
    tot = 0.0
    for p, q in zip(br[:-1], br[1:], strict=True):
        u = p + (q - p) * (g + 1) / 2
        s = np.sqrt(np.maximum(1 - u * u, 0.0))
        a, b = np.maximum(lo_v, -s), np.minimum(hi_v, s)
        ln = np.maximum(b - a, 0.0)
        v = a[:, None] + ln[:, None] * (g[None, :] + 1) / 2
        inner = (f(u[:, None], v) * gw[None, :]).sum(1) * ln / 2
        tot += (inner * gw).sum() * (q - p) / 2
    return tot / (h * h)


def _rule(cam, row, col, n, clipped):
    c = (np.arange(n) + 0.5) / n
    a, b = (x.ravel() for x in np.meshgrid(c, c, indexing="ij"))
    ab = jnp.asarray(np.stack([a, b], -1))
    cov = float(cam.coverage(row, col))
    if clipped:
        ab, w = (np.asarray(x) for x in cam.clip_offsets(row, col, ab))
    else:  # the mean over the grid points that fall inside
        x, y = _film(cam, row, col, a, b)
        w = (x * x + y * y <= 1.0).astype(float)
        ab = np.asarray(ab)
    x, y = _film(cam, row, col, ab[:, 0], ab[:, 1])
    return cov * np.sum(w * _f(x, y)) / np.sum(w)


def test_rim_rule_is_second_order():
    # the sub-pixel midpoint grid moved onto each rim pixel's valid part integrates it to
    # second order; the mean over the grid points inside the circle is first order (its edge
    # moves in steps of a cell), which made auto's sub-pixel ladder erratic on the sky
    cam = Fisheye([0, 0, 0.0], width=12, height=10)
    cov = _exact(cam)
    rim = [(r, c) for r in range(cam.height) for c in range(cam.width)
           if 0.02 < cov[r, c] < 0.98]
    assert len(rim) >= 20
    exact = np.array([_exact_integral(cam, r, c) for r, c in rim])
    # the reference is converged: 24 and 32 Gauss points agree
    np.testing.assert_allclose(exact, [_exact_integral(cam, r, c, 32) for r, c in rim],
                               rtol=1e-10)
    err = {}
    for clipped in (True, False):
        for n in (8, 16, 32, 64):
            got = np.array([_rule(cam, r, c, n, clipped) for r, c in rim])
            err[clipped, n] = np.linalg.norm(got - exact) / np.linalg.norm(exact)
    # measured (x64): 4.0e-4, 7.1e-5, 2.1e-5, 4.9e-6 clipped; 3.2e-3, 1.6e-3, 3.7e-4, 2.2e-4
    # unclipped (order 1.3 over the span, 1.0 to 2.1 step to step)
    span = np.log2(err[True, 8] / err[True, 64]) / 3
    steps = [np.log2(err[True, n] / err[True, 2 * n]) for n in (8, 16, 32)]
    assert span > 1.8 and min(steps) > 1.5, (span, steps, err)
    assert err[True, 16] < err[False, 64]  # 16 x 16 clipped beats 64 x 64 unclipped
    # interior pixels: the identity, weight 1
    ab = jnp.asarray([[0.25, 0.75], [0.5, 0.5]])
    moved, w = cam.clip_offsets(5, 6, ab)
    np.testing.assert_array_equal(np.asarray(moved), np.asarray(ab))
    np.testing.assert_array_equal(np.asarray(w), 1.0)


def test_float32_coverage_of_thin_rim_slivers():
    """The 96 x 96 all-sky camera of models/atmospheres/noon.toml, its coverage computed in
    float32 (the render's default precision) against float64. Rim pixels the circle barely
    enters are slivers: pixel (28, 3) is 0.73 % covered. The antiderivative formula used before
    took the difference of two values ~R^2 pi / 4 (R = 48 pixels): in float32 it gave 0.0074902
    there, 2.6 % too much, and was up to 2.5e-4 of a pixel off on the rim. In pixel units
    (exact corners): measured 6.2e-7 of a pixel at most, 5.6e-6 of the pixel's coverage."""
    import equinox as eqx
    import jax

    cam64 = Fisheye([0, 0, 0.0], width=96, height=96)
    cam32 = eqx.tree_at(lambda c: c.half_fov, cam64, jnp.asarray(cam64.half_fov, jnp.float32))

    def table(cam):
        f = jax.jit(jax.vmap(jax.vmap(cam.coverage, (None, 0)), (0, None)))
        return np.asarray(f(jnp.arange(96), jnp.arange(96)), np.float64)

    c32, c64 = table(cam32), table(cam64)
    assert np.asarray(cam32.coverage(28, 3)).dtype == np.float32
    np.testing.assert_allclose(c64[28, 3], 0.0072986, rtol=1e-4)
    assert np.max(np.abs(c32 - c64)) < 1e-6
    rim = c64 > 1e-4
    assert np.max(np.abs(c32 - c64)[rim] / c64[rim]) < 1e-4
