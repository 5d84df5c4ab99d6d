"""Nebula image models: a density parametrisation and an orthographic view -> image.

Every model is a pure function ``params (dict of arrays) -> image [height, width]``; fitting and
sampling only ever see that function (DESIGN.md). Densities are written for one point and
vmapped. The view is orthographic along -z (camera on +z, image right = +x, image top = +y,
row 0 at the top), as :class:`pmastro.camera.Orthographic` with ``up = +y``: the
line-of-sight quadrature below is the renderer's :class:`~pmastro.integrators.EmissionAbsorption`
(midpoint nodes, exponential integration inside each step) specialised to parallel rays, and
tests/nebula checks it against the renderer to rounding.
"""

from __future__ import annotations

import abc
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..media._nebula import rotation_zyz


def _safe_norm(v):
    sq = jnp.sum(v * v)
    pos = sq > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, sq, 1.0)), 0.0)


# --------------------------------------------------------------------------------------------
# densities: (params dict, one point (3,)) -> density (scalar)
# --------------------------------------------------------------------------------------------
class AbstractDensity(eqx.Module):
    """A parametric density field; ``shapes`` maps each parameter name to its array shape."""

    @property
    def shapes(self) -> dict[str, tuple[int, ...]]:
        return {n: () for n in self.names}

    @property
    @abc.abstractmethod
    def names(self) -> tuple[str, ...]:
        """Parameter names, in the order of ``shapes``."""

    @abc.abstractmethod
    def __call__(self, p, x):
        """Density at one point ``x`` (3,) for the parameter dict ``p``."""


class SphericalShellDensity(AbstractDensity):
    """``n = exp(log_peak) exp(-(|x - c| - radius)^2 / (2 width^2))``, c = (x0, y0, 0).

    Same profile as :class:`pmastro.media.SphericalShell` (``width`` = Gaussian sigma).
    """

    @property
    def names(self):
        return ("x0", "y0", "radius", "width", "log_peak")

    def __call__(self, p, x):
        c = jnp.stack([p["x0"], p["y0"], jnp.zeros_like(p["x0"])])
        r = _safe_norm(x - c)
        return jnp.exp(p["log_peak"] - 0.5 * ((r - p["radius"]) / p["width"]) ** 2)


class EllipsoidalShellDensity(AbstractDensity):
    """:class:`pmastro.media.EllipsoidalShell`'s profile: ``rho = |R^T (x - c) / (a, b, c)|``,
    ``n = exp(log_peak) exp(-(rho - 1)^2 / (2 width^2))``; ZYZ Euler angles alpha, beta, gamma
    [rad]; ``width`` is relative."""

    @property
    def names(self):
        return ("x0", "y0", "a", "b", "c", "alpha", "beta", "gamma", "width", "log_peak")

    def __call__(self, p, x):
        c = jnp.stack([p["x0"], p["y0"], jnp.zeros_like(p["x0"])])
        rot = rotation_zyz(jnp.stack([p["alpha"], p["beta"], p["gamma"]]))
        axes = jnp.stack([p["a"], p["b"], p["c"]])
        rho = _safe_norm((rot.T @ (x - c)) / axes)
        return jnp.exp(p["log_peak"] - 0.5 * ((rho - 1.0) / p["width"]) ** 2)


def _axis_frame(p, x):
    """``x`` in the body frame of centre (x0, y0, 0) and ZYZ angles (alpha, beta, 0)."""
    c = jnp.stack([p["x0"], p["y0"], jnp.zeros_like(p["x0"])])
    rot = rotation_zyz(jnp.stack([p["alpha"], p["beta"], jnp.zeros_like(p["alpha"])]))
    return rot.T @ (x - c)


class BipolarDensity(AbstractDensity):
    """:class:`pmastro.media.BipolarNebula`'s hourglass: radius ``R = waist + (lobe - waist)
    |cos theta|^sharpness`` about the body z axis, oriented by ZYZ angles (alpha, beta, 0)."""

    @property
    def names(self):
        return ("x0", "y0", "waist_radius", "lobe_radius", "width", "sharpness", "alpha",
                "beta", "log_peak")

    def __call__(self, p, x):
        return self.in_body_frame(p, _axis_frame(p, x))

    @staticmethod
    def in_body_frame(p, xb):
        """The hourglass density at ``xb``, already in the body frame (axis = z)."""
        r = _safe_norm(xb)
        cos = jnp.where(r > 0, xb[2] / jnp.where(r > 0, r, 1.0), 0.0)
        ac = jnp.abs(cos)
        pw = jnp.where(ac > 0, jnp.where(ac > 0, ac, 1.0) ** p["sharpness"], 0.0)
        big_r = p["waist_radius"] + (p["lobe_radius"] - p["waist_radius"]) * pw
        return jnp.exp(p["log_peak"] - 0.5 * ((r - big_r) / p["width"]) ** 2)


def _safe_pow(u, q):
    """``u ** q`` for u >= 0 with a finite gradient at u = 0."""
    pos = u > 0
    return jnp.where(pos, jnp.where(pos, u, 1.0) ** q, 0.0)


class BipolarBarrelDensity(AbstractDensity):
    """Bipolar lobes around a barrel-shaped inner shell on one axis (e.g. Ou 5's bright body
    inside faint lobes): the sum of :class:`BipolarDensity` (parameters as there) and a
    super-spheroidal shell ``rho = ((r_perp / body_a)^q + (|z| / body_c)^q)^(1/q)``,
    ``n = exp(body_log_peak) exp(-(rho - 1)^2 / (2 body_width^2))`` with q = ``body_power``
    (2: a spheroid; larger: flatter ends and sides, a barrel), both oriented by the ZYZ angles
    (alpha, beta, 0) about the centre (x0, y0, 0)."""

    @property
    def names(self):
        return BipolarDensity().names + ("body_a", "body_c", "body_power", "body_width",
                                         "body_log_peak")

    def __call__(self, p, x):
        xb = _axis_frame(p, x)  # one frame for both components
        r_perp = _safe_norm(xb[:2])
        q = p["body_power"]
        rho = _safe_pow(_safe_pow(r_perp / p["body_a"], q)
                        + _safe_pow(jnp.abs(xb[2]) / p["body_c"], q), 1.0 / q)
        body = jnp.exp(p["body_log_peak"] - 0.5 * ((rho - 1.0) / p["body_width"]) ** 2)
        return BipolarDensity.in_body_frame(p, xb) + body


class GaussianMixtureDensity(AbstractDensity):
    """A point set of ``k`` Gaussian clumps: parameters ``centers (k, 3)``, ``log_sigma (k,)``,
    ``log_amp (k,)``; ``n = sum_i exp(log_amp_i) exp(-|x - c_i|^2 / (2 sigma_i^2))``."""

    k: int = eqx.field(static=True)

    @property
    def names(self):
        return ("centers", "log_sigma", "log_amp")

    @property
    def shapes(self):
        return {"centers": (self.k, 3), "log_sigma": (self.k,), "log_amp": (self.k,)}

    def __call__(self, p, x):
        d2 = jnp.sum((x[None, :] - p["centers"]) ** 2, axis=1)
        return jnp.sum(jnp.exp(p["log_amp"] - 0.5 * d2 * jnp.exp(-2.0 * p["log_sigma"])))


class AxisymmetricDensity(AbstractDensity):
    """Density on a cell-centred (R, y) grid, rotationally symmetric about the image's vertical
    (+y) axis through the origin, which lies in the sky plane: ``n(x) = g(sqrt(x^2 + z^2), y)``,
    bilinear, clamped to the edge inside ``[0, r_max] x [-y_max, y_max]`` and 0 outside.
    Positivity by log-parametrisation: parameter ``log_n`` of shape ``(ny, nr)`` (row 0 at
    -y_max)."""

    nr: int = eqx.field(static=True)
    ny: int = eqx.field(static=True)
    r_max: float = eqx.field(static=True)
    y_max: float = eqx.field(static=True)

    @property
    def names(self):
        return ("log_n",)

    @property
    def shapes(self):
        return {"log_n": (self.ny, self.nr)}

    def __call__(self, p, x):
        g = jnp.exp(p["log_n"])
        r = _safe_norm(jnp.stack([x[0], x[2]]))
        u = r / self.r_max * self.nr - 0.5
        v = (x[1] + self.y_max) / (2 * self.y_max) * self.ny - 0.5
        inside = (r <= self.r_max) & (jnp.abs(x[1]) <= self.y_max)
        u = jnp.clip(u, 0.0, self.nr - 1.0)
        v = jnp.clip(v, 0.0, self.ny - 1.0)
        i0 = jnp.minimum(jnp.floor(u), max(self.nr - 2, 0))
        j0 = jnp.minimum(jnp.floor(v), max(self.ny - 2, 0))
        fu, fv = u - i0, v - j0
        i0, j0 = i0.astype(jnp.int32), j0.astype(jnp.int32)
        i1 = jnp.minimum(i0 + 1, self.nr - 1)
        j1 = jnp.minimum(j0 + 1, self.ny - 1)
        val = ((1 - fv) * ((1 - fu) * g[j0, i0] + fu * g[j0, i1])
               + fv * ((1 - fu) * g[j1, i0] + fu * g[j1, i1]))
        return jnp.where(inside, val, 0.0)


DENSITIES = {
    "spherical_shell": SphericalShellDensity,
    "ellipsoidal_shell": EllipsoidalShellDensity,
    "bipolar": BipolarDensity,
    "bipolar_barrel": BipolarBarrelDensity,
    "gaussian_mixture": GaussianMixtureDensity,
    "axisymmetric": AxisymmetricDensity,
}


# --------------------------------------------------------------------------------------------
# line-of-sight quadrature and image-plane effects
# --------------------------------------------------------------------------------------------
def _one_minus_exp_over(sig, dt):
    """(1 - exp(-sig dt)) / sig with the sig -> 0 limit dt (as the renderer)."""
    x = sig * dt
    small = x < 1e-6
    safe = jnp.where(small, 1.0, sig)
    return jnp.where(small, dt * (1.0 - 0.5 * x), -jnp.expm1(-x) / safe)


def integrate_los(n, dt, *, emissivity, power: int, kappa=None):
    """Emission-absorption along axis 0 of ``n`` [nsteps, ...] (ordered from the observer):
    ``L = sum_k T_k eps_k (1 - exp(-sigma_k dt)) / sigma_k`` with ``eps = emissivity n^power``
    and ``sigma_t = kappa n``; ``kappa=None`` is optically thin (``L = sum eps dt``)."""
    eps = emissivity * (n * n if power == 2 else n)
    if kappa is None:
        return jnp.sum(eps, axis=0) * dt
    sig = kappa * n
    tau_after = jnp.cumsum(sig * dt, axis=0)
    T_start = jnp.exp(-(tau_after - sig * dt))
    return jnp.sum(T_start * eps * _one_minus_exp_over(sig, dt), axis=0)


def gaussian_psf(image, sigma_px):
    """Convolve ``image`` [H, W] with a Gaussian PSF of standard deviation ``sigma_px`` pixels
    by FFT, zero-padded by 4 sigma (no wrap-around); ``sigma_px`` is a Python float."""
    H, W = image.shape
    pad = max(1, int(math.ceil(4.0 * float(sigma_px))))
    big = jnp.pad(image, ((pad, pad), (pad, pad)))
    fy = jnp.fft.fftfreq(H + 2 * pad)
    fx = jnp.fft.rfftfreq(W + 2 * pad)
    f2 = fy[:, None] ** 2 + fx[None, :] ** 2
    transfer = jnp.exp(-2.0 * (jnp.pi * sigma_px) ** 2 * f2)
    out = jnp.fft.irfft2(jnp.fft.rfft2(big) * transfer, s=big.shape)
    return out[pad:pad + H, pad:pad + W]


class View(eqx.Module):
    """Orthographic image geometry: ``height x width`` pixels spanning ``extent`` world units
    horizontally (square pixels), integrated over ``z in [-depth, depth]`` with ``nz`` midpoint
    steps, one ray per pixel centre."""

    height: int = eqx.field(static=True)
    width: int = eqx.field(static=True)
    nz: int = eqx.field(static=True)
    extent: float = eqx.field(static=True)
    depth: float = eqx.field(static=True)

    def __check_init__(self):
        for name in ("height", "width", "nz"):
            v = getattr(self, name)
            if not isinstance(v, (int, np.integer)) or v < 1:
                raise ValueError(f"View.{name}={v!r} must be an integer >= 1.")
        for name in ("extent", "depth"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and v > 0 and math.isfinite(v)):
                raise ValueError(f"View.{name}={v!r} must be a finite number > 0.")

    @property
    def pixel(self) -> float:
        return self.extent / self.width

    @property
    def dz(self) -> float:
        return 2.0 * self.depth / self.nz

    def points(self, dtype=None):
        """Sample points [nz, H, W, 3], ordered from the observer (z decreasing)."""
        dtype = dtype or jnp.result_type(float)
        px = self.pixel
        xs = (jnp.arange(self.width, dtype=dtype) + 0.5) * px - 0.5 * self.extent
        ys = 0.5 * self.height * px - (jnp.arange(self.height, dtype=dtype) + 0.5) * px
        zs = self.depth - (jnp.arange(self.nz, dtype=dtype) + 0.5) * self.dz
        z, y, x = jnp.meshgrid(zs, ys, xs, indexing="ij")
        return jnp.stack([x, y, z], -1)

    def camera(self, *, distance: float = 3.0):
        """The equivalent :class:`pmastro.camera.Orthographic` (for renderer cross-checks)."""
        from ..camera import Orthographic

        return Orthographic([0.0, 0.0, distance], [0.0, 0.0, 0.0], [0.0, 1.0, 0.0],
                            extent=self.extent, width=self.width, height=self.height)


class EmissionImage(eqx.Module):
    """Emission nebula (optionally with dust absorption ``sigma_t = kappa n``) seen
    orthographically, with an optional Gaussian PSF and a sky background.

    ``image = psf * [emissivity * integral T n^power dz] + sky``. ``power = 2`` for recombination
    lines (n_e^2), 1 for emission proportional to n. Parameters: the density's, plus ``sky``.
    """

    density: AbstractDensity
    view: View
    emissivity: float = eqx.field(static=True, default=1.0)
    power: int = eqx.field(static=True, default=2)
    kappa: float | None = eqx.field(static=True, default=None)
    psf_sigma_px: float | None = eqx.field(static=True, default=None)

    def __check_init__(self):
        if self.power not in (1, 2):
            raise ValueError(f"EmissionImage.power={self.power!r}; allowed: 1 or 2.")

    @property
    def shapes(self):
        return {**self.density.shapes, "sky": ()}

    def density_volume(self, p):
        """Density at the view's sample points [nz, H, W]."""
        pts = self.view.points(jnp.result_type(p["sky"]))
        flat = pts.reshape(-1, 3)
        return jax.vmap(lambda x: self.density(p, x))(flat).reshape(pts.shape[:-1])

    def __call__(self, p):
        n = self.density_volume(p)
        img = integrate_los(n, self.view.dz, emissivity=self.emissivity, power=self.power,
                            kappa=self.kappa)
        if self.psf_sigma_px is not None:
            img = gaussian_psf(img, self.psf_sigma_px)
        return img + p["sky"]

    def mass_integral(self, p):
        """``integral n dV`` over the view's box [density units x world units^3]."""
        n = self.density_volume(p)
        return jnp.sum(n) * self.view.pixel ** 2 * self.view.dz


class RadialEmissionImage(eqx.Module):
    """:class:`EmissionImage` of a spherically symmetric density (e.g.
    :class:`SphericalShellDensity`), computed on a 1-D grid of ``nb`` impact parameters and
    interpolated linearly to the pixels: ``nb x nz`` density evaluations instead of
    ``H x W x nz`` (the same z nodes, so it equals :class:`EmissionImage` at the grid's impact
    parameters; the interpolation error is O(db^2) and tested). The density must depend on
    ``|x - (x0, y0, 0)|`` only."""

    density: AbstractDensity
    view: View
    emissivity: float = eqx.field(static=True, default=1.0)
    power: int = eqx.field(static=True, default=2)
    kappa: float | None = eqx.field(static=True, default=None)
    psf_sigma_px: float | None = eqx.field(static=True, default=None)
    nb: int = eqx.field(static=True, default=256)

    @property
    def shapes(self):
        return {**self.density.shapes, "sky": ()}

    def _bmax(self):
        v = self.view
        return float(np.hypot(v.extent, v.height * v.pixel))  # covers any centre in the image

    def __call__(self, p):
        v = self.view
        dtype = jnp.result_type(p["sky"])
        b = jnp.linspace(0.0, self._bmax(), self.nb, dtype=dtype)
        zs = v.depth - (jnp.arange(v.nz, dtype=dtype) + 0.5) * v.dz
        c = jnp.stack([p["x0"], p["y0"], jnp.zeros_like(p["x0"])])
        # points at impact parameter b along +x from the centre
        pts = jnp.stack(jnp.broadcast_arrays(b[None, :] + c[0], jnp.zeros((v.nz, 1), dtype)
                                             + c[1], zs[:, None]), -1)
        n = jax.vmap(lambda x: self.density(p, x))(pts.reshape(-1, 3)).reshape(v.nz, self.nb)
        prof = integrate_los(n, v.dz, emissivity=self.emissivity, power=self.power,
                             kappa=self.kappa)
        pts_img = v.points(dtype)[0]
        dx = pts_img[..., 0] - p["x0"]
        dy = pts_img[..., 1] - p["y0"]
        bp = jnp.sqrt(dx * dx + dy * dy)
        img = jnp.interp(bp, b, prof)
        if self.psf_sigma_px is not None:
            img = gaussian_psf(img, self.psf_sigma_px)
        return img + p["sky"]

    def mass_integral(self, p):
        return EmissionImage(self.density, self.view).mass_integral(p)


class ReflectionImage(eqx.Module):
    """Reflection nebula: a spherical dust shell (albedo, HG ``g``) single-scattering the light
    of a central point star, rendered by :class:`pmastro.integrators.SingleScattering`.

    Parameters: ``radius``, ``width``, ``log_peak`` (dust density; ``sigma_t = kappa n``),
    ``log_intensity`` (star [W/sr]) and ``sky``. Cost is the renderer's (no closed form).
    """

    view: View
    kappa: float = eqx.field(static=True, default=1.0)
    albedo: float = eqx.field(static=True, default=0.6)
    g: float = eqx.field(static=True, default=0.6)
    num_steps: int = eqx.field(static=True, default=64)

    @property
    def shapes(self):
        return {k: () for k in ("radius", "width", "log_peak", "log_intensity", "sky")}

    def scene(self, p):
        from .. import media, phase
        from ..lights import PointLight
        from ..scene import Scene

        h = self.view.depth
        box = jnp.array([[-h, -h, -h], [h, h, h]], dtype=jnp.result_type(p["radius"]))
        m = media.SphericalShell(p["radius"], p["width"], jnp.exp(p["log_peak"]),
                                 sigma_t=self.kappa, albedo=self.albedo,
                                 phase=phase.HenyeyGreenstein(self.g), bounds=box)
        return Scene(m, PointLight(jnp.zeros(3, box.dtype), jnp.exp(p["log_intensity"])))

    def __call__(self, p):
        from ..integrators import SingleScattering
        from ..render import render_image

        img = render_image(self.scene(p), self.view.camera(),
                           SingleScattering(self.num_steps, sampling="equiangular"), spp=1)
        return img[..., 0] + p["sky"]


# --------------------------------------------------------------------------------------------
# voxel grids seen along the grid axes
# --------------------------------------------------------------------------------------------
AXIS_VIEWS = ("z", "x", "y")


def _axis_stack(vol, axis: str):
    """Reorder a [z, y, x] volume to [step (from the observer), row, col] for an orthographic
    view from ``+axis`` (as :func:`axis_camera`)."""
    if axis == "z":  # right +x, up +y
        return vol[::-1, ::-1, :]
    if axis == "x":  # right -z, up +y
        return jnp.transpose(vol, (2, 1, 0))[::-1, ::-1, ::-1]
    if axis == "y":  # right +x, up -z
        return jnp.transpose(vol, (1, 0, 2))[::-1, :, :]
    raise ValueError(f"view axis {axis!r}; allowed: {AXIS_VIEWS}.")


def axis_camera(axis: str, n: int, half: float = 1.0, distance: float = 3.0):
    """The :class:`pmastro.camera.Orthographic` whose pixels are the voxel columns of a cube
    grid of ``n`` voxels a side over ``[-half, half]^3`` seen from ``+axis``."""
    from ..camera import Orthographic

    o = {"z": (0, 0, distance), "x": (distance, 0, 0), "y": (0, distance, 0)}[axis]
    up = (0.0, 0.0, -1.0) if axis == "y" else (0.0, 1.0, 0.0)
    return Orthographic(o, (0.0, 0.0, 0.0), up, extent=2 * half, width=n, height=n)


class VoxelImages(eqx.Module):
    """Emission-absorption images of a cube voxel grid ``[z, y, x]`` (``n`` voxels a side over
    ``[-half, half]^3``) from the grid's axes, one ray per voxel column and one node per voxel:
    equal to rendering :class:`pmastro.media.Grid` with ``EmissionAbsorption(n)`` and
    :func:`axis_camera`. Parameter ``log_n`` (positivity by log-parametrisation)."""

    n: int = eqx.field(static=True)
    half: float = eqx.field(static=True, default=1.0)
    views: tuple[str, ...] = eqx.field(static=True, default=AXIS_VIEWS)
    emissivity: float = eqx.field(static=True, default=1.0)
    power: int = eqx.field(static=True, default=2)
    kappa: float | None = eqx.field(static=True, default=None)

    def __check_init__(self):
        bad = [v for v in self.views if v not in AXIS_VIEWS]
        if bad or not self.views:
            raise ValueError(f"VoxelImages.views={self.views!r}; allowed: a non-empty subset "
                             f"of {AXIS_VIEWS}.")

    @property
    def shapes(self):
        return {"log_n": (self.n, self.n, self.n)}

    def images_of(self, vol):
        dt = 2.0 * self.half / self.n
        return jnp.stack([integrate_los(_axis_stack(vol, a), dt, emissivity=self.emissivity,
                                        power=self.power, kappa=self.kappa)
                          for a in self.views])

    def __call__(self, p):
        return self.images_of(jnp.exp(p["log_n"]))

    def mass_integral(self, p):
        return jnp.sum(jnp.exp(p["log_n"])) * (2.0 * self.half / self.n) ** 3


# --------------------------------------------------------------------------------------------
# regularisation
# --------------------------------------------------------------------------------------------
def smoothness(u):
    """Sum of squared first differences of ``u`` along every axis."""
    return sum(jnp.sum(jnp.diff(u, axis=a) ** 2) for a in range(u.ndim))


def total_variation(u, eps: float = 1e-3):
    """Smoothed isotropic total variation ``sum sqrt(|grad u|^2 + eps^2)`` (forward
    differences, cropped to the common interior)."""
    g2 = 0.0
    for a in range(u.ndim):
        d = jnp.diff(u, axis=a)
        g2 = g2 + d[tuple(slice(0, s - 1) if i != a else slice(None)
                          for i, s in enumerate(u.shape))] ** 2
    return jnp.sum(jnp.sqrt(g2 + eps * eps))
