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
                               atol=1e-12)


def test_rays_outside_the_circle_stay_on_its_rim():
    cam = Fisheye([0, 0, 0.0], fov_deg=180.0, width=8, height=8)
    _, d, valid = cam.ray(jnp.asarray(0.0), jnp.asarray(0.0))  # image corner
    assert not bool(valid)
    assert abs(float(d[2])) < 1e-7  # on the horizon, not below it
