"""Cameras: pixel (row, column, sub-pixel offset) -> ray.

Convention (as shared/reference/mitsuba/README.md): image ``[row, col]`` with row 0 at the top;
film coordinates ``u = (col + a)/W``, ``v = (row + b)/H`` with ``(a, b)`` in ``[0, 1)^2``; for a
camera on +z looking at the origin with +y up, image right is +x and image top is +y. A pixel's
value is the average radiance over its footprint: renderers draw ``(a, b)`` per sample.
"""

from __future__ import annotations

import abc

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from ._checks import as_float_array, check_open_range, check_positive
from ._checks import as_vec3 as _vec3


def _size(name, n):
    if not isinstance(n, (int, np.integer)) or n < 1:
        raise ValueError(f"{name}={n!r} must be an integer >= 1.")
    return int(n)


def look_at_frame(owner, origin, target, up):
    """Unit vectors (right, true_up, forward) of a camera at ``origin`` looking at ``target``."""
    f = np.asarray(target, float) - np.asarray(origin, float)
    if np.linalg.norm(f) == 0:
        raise ValueError(f"{owner}: target equals origin {list(np.asarray(origin))}.")
    f = f / np.linalg.norm(f)
    u = np.asarray(up, float)
    r = np.cross(f, u)
    if np.linalg.norm(r) < 1e-9:
        raise ValueError(f"{owner}.up={list(u)} is parallel to the viewing direction.")
    r = r / np.linalg.norm(r)
    u = np.cross(r, f)
    return r, u, f


class AbstractCamera(eqx.Module):
    width: eqx.AbstractVar[int]
    height: eqx.AbstractVar[int]

    @abc.abstractmethod
    def ray(self, u, v):
        """Ray for film coordinates (u, v) in [0, 1): ``(origin, direction, valid)``."""

    def pixel_ray(self, row, col, a, b):
        u = (col + a) / self.width
        v = (row + b) / self.height
        return self.ray(u, v)

    def coverage(self, row, col):
        """Fraction of the pixel's footprint where rays are valid, or None where every ray is
        (the default). A camera with invalid regions returns it exactly, and its ``ray``
        still returns a usable direction for invalid film positions (on the valid region's
        edge), so a pixel is ``coverage x`` the mean over its valid part (the sub-pixel
        rule moved there by :meth:`clip_offsets`)."""
        return None

    def clip_offsets(self, row, col, ab):
        """Sub-pixel offsets ``ab`` [n, 2] moved into the pixel's valid part, and a weight per
        offset (the length of the valid chord it was moved along), or None where every ray is
        valid (the default). A camera with :meth:`coverage` implements it so that a rule on
        the square stays a rule of the same order on the valid part."""
        return None


class Perspective(AbstractCamera):
    """Pinhole camera; ``fov_deg`` is the horizontal field of view (vertical follows the
    aspect ratio)."""

    origin: jnp.ndarray
    right: jnp.ndarray
    up: jnp.ndarray
    forward: jnp.ndarray
    tan_half: jnp.ndarray
    width: int = eqx.field(static=True)
    height: int = eqx.field(static=True)

    def __init__(self, origin, target, up=(0.0, 1.0, 0.0), fov_deg=30.0, width=128, height=128):
        self.origin = _vec3("Perspective.origin", origin)
        _vec3("Perspective.target", target)
        _vec3("Perspective.up", up)
        fov = check_open_range("Perspective.fov_deg", as_float_array("Perspective.fov_deg",
                                                                   fov_deg, ndim=0), 0.0, 180.0)
        r, u, f = look_at_frame("Perspective", origin, target, up)
        self.right, self.up, self.forward = (jnp.asarray(x) for x in (r, u, f))
        self.tan_half = jnp.tan(jnp.radians(fov) / 2)
        self.width = _size("Perspective.width", width)
        self.height = _size("Perspective.height", height)

    def ray(self, u, v):
        aspect = self.height / self.width
        x = (2 * u - 1) * self.tan_half
        y = (1 - 2 * v) * self.tan_half * aspect
        d = x * self.right + y * self.up + self.forward
        return self.origin, d / jnp.linalg.norm(d), jnp.array(True)

    def project(self, x):
        """Film position ``(col, row)`` in pixel units (fractional) of the point ``x``
        (NumPy, eager), or None when ``x`` is behind the camera."""
        v = np.asarray(x, float) - np.asarray(self.origin)
        z = float(np.dot(v, np.asarray(self.forward)))
        if z <= 0:
            return None
        t = float(self.tan_half)
        u = (np.dot(v, np.asarray(self.right)) / z / t + 1) / 2
        w = (1 - np.dot(v, np.asarray(self.up)) / z / (t * self.height / self.width)) / 2
        return float(u * self.width), float(w * self.height)


class Orthographic(AbstractCamera):
    """Parallel rays along ``target - origin``; the film is ``extent`` wide (world units) and
    centred on ``origin`` (astronomical images, nadir satellite views)."""

    origin: jnp.ndarray
    right: jnp.ndarray
    up: jnp.ndarray
    forward: jnp.ndarray
    extent: jnp.ndarray
    width: int = eqx.field(static=True)
    height: int = eqx.field(static=True)

    def __init__(self, origin, target, up=(0.0, 1.0, 0.0), extent=2.0, width=128, height=128):
        self.origin = _vec3("Orthographic.origin", origin)
        self.extent = check_positive("Orthographic.extent",
                                     as_float_array("Orthographic.extent", extent, ndim=0))
        r, u, f = look_at_frame("Orthographic", origin, target, up)
        self.right, self.up, self.forward = (jnp.asarray(x) for x in (r, u, f))
        self.width = _size("Orthographic.width", width)
        self.height = _size("Orthographic.height", height)

    def ray(self, u, v):
        half_w = 0.5 * self.extent
        half_h = half_w * self.height / self.width
        o = self.origin + (2 * u - 1) * half_w * self.right + (1 - 2 * v) * half_h * self.up
        return o, self.forward, jnp.array(True)


# Gauss-Legendre nodes of Fisheye.coverage: 12 keep the covered area of a 5 x 5 image within
# 1e-15 of the closed form in float64 (8 nodes: 1.6e-14, 4: 5.9e-8)
_GL_COVER = np.polynomial.legendre.leggauss(12)


class Fisheye(AbstractCamera):
    """Equidistant fisheye (all-sky): the angle from ``zenith`` grows linearly with the distance
    from the image centre, reaching ``fov_deg/2`` on the inscribed circle. Looking up from the
    ground with ``north`` toward the image top, east is to the image **left** (sky charts).
    Film positions outside the circle are invalid (radiance 0); a pixel on the rim is its
    exact covered fraction (:meth:`coverage`) times the mean radiance of its valid part."""

    origin: jnp.ndarray
    zenith: jnp.ndarray
    north: jnp.ndarray
    east: jnp.ndarray
    half_fov: jnp.ndarray
    width: int = eqx.field(static=True)
    height: int = eqx.field(static=True)

    def __init__(self, origin, zenith=(0.0, 0.0, 1.0), north=(0.0, 1.0, 0.0), fov_deg=180.0,
                 width=128, height=128):
        self.origin = _vec3("Fisheye.origin", origin)
        z = np.asarray(_vec3("Fisheye.zenith", zenith), float)
        z = z / np.linalg.norm(z)
        n = np.asarray(_vec3("Fisheye.north", north), float)
        n = n - np.dot(n, z) * z
        if np.linalg.norm(n) < 1e-9:
            raise ValueError("Fisheye.north must not be parallel to zenith.")
        n = n / np.linalg.norm(n)
        self.zenith, self.north = jnp.asarray(z), jnp.asarray(n)
        self.east = jnp.asarray(np.cross(n, z))
        fov = check_open_range("Fisheye.fov_deg", as_float_array("Fisheye.fov_deg", fov_deg,
                                                                 ndim=0), 0.0, 360.0 + 1e-9)
        self.half_fov = jnp.radians(fov) / 2
        self.width = _size("Fisheye.width", width)
        self.height = _size("Fisheye.height", height)

    def ray(self, u, v):
        x = 2 * u - 1  # image right
        y = (1 - 2 * v) * self.height / self.width  # image up
        r = jnp.sqrt(x * x + y * y)
        theta = jnp.minimum(r, 1.0) * self.half_fov  # outside the circle: the ray on its rim
        phi = jnp.arctan2(y, x)
        # image right = west = -east, image up = north
        d = (jnp.sin(theta) * (jnp.cos(phi) * (-self.east) + jnp.sin(phi) * self.north)
             + jnp.cos(theta) * self.zenith)
        return self.origin, d, r <= 1.0

    def coverage(self, row, col):
        """Exact fraction of pixel (row, col) inside the image circle: pixels on the rim are
        partly outside, where the radiance is 0 by definition.

        In pixel units, where the pixel's corners and the circle's radius R = width / 2 are
        integers or half-integers (exact in float32 and float64). The square is turned (a swap
        of the axes and a mirror, symmetries of the circle) so that the rim crosses it at most
        45 deg from the along-axis P; its area inside the circle is then
        ``int_{P0}^{P0+1} clip(s(P) - Q0, 0, 1) dP`` with ``s(P) = sqrt(R^2 - P^2)``, in pieces
        between the points where s crosses Q0 and Q0 + 1: 1 or 0 on some, and on the others
        ``s - Q0 = (R^2 - Q0^2 - P^2) / (s + Q0)`` by 12-point Gauss-Legendre (a smooth
        integrand; R^2 - Q0^2 is exact). The antiderivative of s used before took the
        difference of two values ~R^2 pi / 4 to get a sliver's area: in float32 a rim pixel
        covered 0.73 % came out 2.6 % too large (tests/render/test_fisheye.py)."""
        dt = self.half_fov.dtype
        R = 0.5 * self.width
        x0 = jnp.asarray(col, dt) - R  # the square [x0, x0 + 1] x [y0, y0 + 1], y up
        y0 = 0.5 * self.height - jnp.asarray(row, dt) - 1.0
        swap = jnp.abs(x0 + 0.5) > jnp.abs(y0 + 0.5)
        p0 = jnp.where(swap, y0, x0)
        q0 = jnp.where(swap, x0, y0)
        q0 = jnp.where(q0 + 0.5 < 0.0, -q0 - 1.0, q0)  # mirror: the centre's Q >= 0
        q1 = q0 + 1.0
        rq0 = R * R - q0 * q0  # exact
        c0 = jnp.sqrt(jnp.maximum(rq0, 0.0))  # s(P) = Q0 at P = +-c0
        c1 = jnp.sqrt(jnp.maximum(R * R - q1 * q1, 0.0))  # s(P) = Q0 + 1 at P = +-c1
        pts = jnp.sort(jnp.clip(jnp.stack([p0, p0 + 1.0, -c0, c0, -c1, c1]), p0, p0 + 1.0))
        a, b = pts[:-1], pts[1:]
        m, half = 0.5 * (a + b), 0.5 * (b - a)

        def s_of(p):
            return jnp.sqrt(jnp.maximum(R * R - p * p, 0.0))

        sm = s_of(m)
        xi, wi = _GL_COVER
        p = m[:, None] + half[:, None] * jnp.asarray(xi, dt)[None, :]
        part = jnp.sum(jnp.asarray(wi, dt)[None, :] * (rq0 - p * p) / (s_of(p) + q0), axis=1)
        area = jnp.sum(jnp.where(sm >= q1, b - a, jnp.where(sm <= q0, 0.0, half * part)))
        return jnp.clip(area, 0.0, 1.0)

    def clip_offsets(self, row, col, ab):
        """Sub-pixel offsets moved onto the part of the pixel inside the image circle.

        The pixel's square is swept along the coordinate that crosses the rim less steeply
        (film x where the rim is closer to horizontal at the pixel centre, y where it is closer
        to vertical); on each line of the sweep the circle leaves one chord, [lo, hi] in pixel
        units, and the offset's other coordinate t is moved to lo + t (hi - lo) with weight
        hi - lo. For an interior pixel this is the identity with weight 1. A midpoint grid
        then integrates the valid part to second order (the swept chord length has a kink, not
        a jump, where the rim leaves the pixel), where the mean over the grid points that fall
        inside is first order: its edge moves in steps of a cell, and radiance is steepest
        at the horizon, on the rim (measured in tests/render/test_fisheye.py)."""
        dt = self.half_fov.dtype
        a, b = ab[:, 0], ab[:, 1]
        W, H = self.width, self.height
        col = jnp.asarray(col, dt)
        row = jnp.asarray(row, dt)
        # pixel centre in film units: x right, y up, the circle x^2 + y^2 <= 1
        xc = 2 * (col + 0.5) / W - 1
        yc = (1 - 2 * (row + 0.5) / H) * H / W
        # sweep in y (a chord in x per line) where the rim is steep in x: |x| > |y|
        x_chords = jnp.abs(xc) > jnp.abs(yc)
        y = (1 - 2 * (row + b) / H) * H / W
        s = jnp.sqrt(jnp.maximum(1.0 - y * y, 0.0))
        x0 = 2 * col / W - 1
        lo_a = jnp.clip((-s - x0) * W / 2, 0.0, 1.0)
        hi_a = jnp.clip((s - x0) * W / 2, 0.0, 1.0)
        x = 2 * (col + a) / W - 1
        s = jnp.sqrt(jnp.maximum(1.0 - x * x, 0.0))
        lo_b = jnp.clip((H - s * W) / 2 - row, 0.0, 1.0)
        hi_b = jnp.clip((H + s * W) / 2 - row, 0.0, 1.0)
        la = jnp.maximum(hi_a - lo_a, 0.0)
        lb = jnp.maximum(hi_b - lo_b, 0.0)
        na = jnp.where(x_chords, lo_a + a * la, a)
        nb = jnp.where(x_chords, b, lo_b + b * lb)
        return jnp.stack([na, nb], -1), jnp.where(x_chords, la, lb)

