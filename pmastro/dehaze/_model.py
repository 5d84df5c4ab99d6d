"""Forward model of a hazy TOA image and its per-pixel inversion.

TOA reflectance of a Lambertian surface ``rho_s`` in one band (plane-parallel terms of
:func:`pmastro.planeparallel.solve`, surface="superposition")::

    rho_toa = rho_path + T_down T_up rho_s / (1 - S rho_s)

and its inverse ``rho_s = y / (T_down T_up + S y)`` with ``y = rho_toa - rho_path``.

The terms depend on the band (Rayleigh optical depth at the band centre and the surface
pressure, ozone), on the aerosol type (single-scattering albedo and HG asymmetry, fixed over
wavelength), on the aerosol optical depth *in the band* ``tau_a = AOD550 (lambda/550)^-alpha``
and on the geometry. Because (AOD550, alpha) enter only through the band's ``tau_a``, a
:class:`TermsLUT` is tabulated over ``tau_a`` (per band), sun zenith, view zenith and relative
azimuth, and interpolated with tensor-product Catmull-Rom cubics (differentiable in every
coordinate). Axes with one node are exact (no interpolation): that is what the CLI builds for a
scene of known geometry. Pressure and aerosol type are fixed when the table is built.

Geometry convention: ``relative_azimuth_deg`` = |sun azimuth - view azimuth| (view azimuth =
direction from the pixel to the sensor), so 0 is the backscatter (hot-spot) side and 180 is
forward scattering; it is the solver's ``dphi = 180 - relative_azimuth``.
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..phase import HenyeyGreenstein
from ..planeparallel import Atmosphere, solve
from ._sensors import Band

__all__ = ["AEROSOL_TYPES", "AerosolType", "Terms", "TermsLUT", "build_lut", "direct_terms",
           "band_integrated_terms", "forward", "invert", "invert_with_uncertainty",
           "check_geometry"]


@dataclasses.dataclass(frozen=True)
class AerosolType:
    """Aerosol optical model: single-scattering albedo and HG asymmetry g (wavelength-flat)."""

    name: str
    ssa: float
    g: float


# Indicative values in the spirit of the 6S/OPAC basic models (mid-visible): not a Mie model.
AEROSOL_TYPES = {
    "continental": AerosolType("continental", 0.90, 0.65),
    "maritime": AerosolType("maritime", 0.98, 0.75),
    "urban": AerosolType("urban", 0.80, 0.65),
    "desert": AerosolType("desert", 0.92, 0.72),
}

SUN_ZENITH_MAX = 85.0
VIEW_ZENITH_MAX = 70.0


def aerosol_type(name: str) -> AerosolType:
    if name not in AEROSOL_TYPES:
        raise ValueError(f"aerosol type {name!r} is unknown; allowed: "
                         f"{', '.join(AEROSOL_TYPES)}.")
    return AEROSOL_TYPES[name]


def check_geometry(sun_zenith_deg, view_zenith_deg, relative_azimuth_deg):
    """Eager range check of a scene geometry [deg]; returns floats."""
    vals = {}
    for name, v, lo, hi in (("sun_zenith", sun_zenith_deg, 0.0, SUN_ZENITH_MAX),
                            ("view_zenith", view_zenith_deg, 0.0, VIEW_ZENITH_MAX),
                            ("relative_azimuth", relative_azimuth_deg, 0.0, 360.0)):
        try:
            f = float(v)
        except (TypeError, ValueError) as e:
            raise ValueError(f"{name}={v!r} is not a number.") from e
        if not np.isfinite(f) or not (lo <= f <= hi) or (name == "sun_zenith" and f >= 90):
            raise ValueError(f"{name}={f} deg is outside the allowed range [{lo}, {hi}] deg.")
        vals[name] = f
    raa = vals["relative_azimuth"]
    vals["relative_azimuth"] = 360.0 - raa if raa > 180.0 else raa
    return vals["sun_zenith"], vals["view_zenith"], vals["relative_azimuth"]


class Terms(eqx.Module):
    """Atmospheric-correction terms per band (arrays of shape (n_bands,))."""

    path: jax.Array     # rho_path
    t_down: jax.Array   # total (direct + diffuse) downward transmittance of the beam
    t_up: jax.Array     # total upward transmittance toward the sensor
    s: jax.Array        # spherical albedo of the atmosphere seen from below

    @property
    def t(self):
        return self.t_down * self.t_up


# ----------------------------------------------------------------------------- direct solves

def _column(lam, ozone, ssa, g, pressure, tau_a, mu0, view_mu, dphi, nstr):
    atm = Atmosphere(aod_550=tau_a, angstrom_exponent=jnp.zeros((), tau_a.dtype),
                     aerosol_ssa=ssa, aerosol_phase=HenyeyGreenstein(g), pressure_hpa=pressure,
                     absorber_tau=ozone)
    # alpha = 0: the band's aerosol optical depth is tau_a at any wavelength
    sol = solve(atm.layers(lam), mu0=mu0, view_mu=view_mu, view_dphi_deg=dphi, nstr=nstr)
    return sol.path_reflectance, sol.T_mu0_total, sol.T_up, sol.S_bottom


@eqx.filter_jit
def _columns(lam, ozone, ssa, g, pressure, tau_a, mu0, view_mu, dphi, nstr):
    f = lambda t, m: _column(lam, ozone, ssa, g, pressure, t, m, view_mu, dphi, nstr)
    return jax.vmap(f)(tau_a, mu0)


CHUNK = 16  # columns per compiled call: one compilation serves every table of a view grid


def _solve_many(lam, ozone, aer, pressure, tau_a, mu0, view_mu, dphi, nstr):
    """Terms for many (tau_a, mu0) pairs (1-D arrays), fixed view grid; NumPy outputs."""
    tau_a = np.asarray(tau_a, float)
    mu0 = np.asarray(mu0, float)
    n = tau_a.size
    pad = (-n) % CHUNK
    ta = np.concatenate([tau_a, np.full(pad, tau_a[-1])])
    m0 = np.concatenate([mu0, np.full(pad, mu0[-1])])
    f64 = lambda x: jnp.asarray(x, dtype=jnp.float64)
    outs = []
    for i in range(0, n + pad, CHUNK):
        r = _columns(f64(lam), f64(ozone), f64(aer.ssa), f64(aer.g), f64(pressure),
                     f64(ta[i:i + CHUNK]), f64(m0[i:i + CHUNK]), f64(view_mu), f64(dphi), nstr)
        outs.append([np.asarray(x) for x in r])
    return [np.concatenate([o[k] for o in outs])[:n] for k in range(4)]


def direct_terms(bands, *, aod_550, angstrom_exponent, sun_zenith_deg, view_zenith_deg,
                 relative_azimuth_deg, aerosol="continental", pressure_hpa=1013.25, nstr=8,
                 wavelength_nm=None):
    """Terms from direct plane-parallel solves at the band centres (the reference for the LUT).

    ``wavelength_nm`` overrides the centres (used for band integration). NumPy (n_bands,)."""
    aer = aerosol_type(aerosol) if isinstance(aerosol, str) else aerosol
    sz, vz, raa = check_geometry(sun_zenith_deg, view_zenith_deg, relative_azimuth_deg)
    mu0 = np.cos(np.deg2rad(sz))
    mu = np.array([np.cos(np.deg2rad(vz))])
    dphi = np.array([180.0 - raa])
    lams = [b.centre_nm for b in bands] if wavelength_nm is None else list(wavelength_nm)
    out = []
    for b, lam in zip(bands, lams, strict=True):
        tau = aod_550 * (lam / 550.0) ** (-angstrom_exponent)
        p, td, tu, s = _solve_many(lam, b.ozone_tau, aer, pressure_hpa, [tau], [mu0], mu, dphi,
                                   nstr)
        out.append((p[0, 0, 0], td[0], tu[0, 0], s[0]))
    p, td, tu, s = (np.array(x) for x in zip(*out, strict=True))
    return Terms(path=p, t_down=td, t_up=tu, s=s)


def band_integrated_terms(bands, *, n_wavelengths=5, **kw):
    """Terms averaged over each band's box response, weighted by the solar spectrum (ASTM
    G173, :func:`pmastro.spectrum.solar_irradiance`): ``<rho_path> = int E rho_path / int E``
    and likewise for the transmittances and S (an approximation for T and S too: the exact
    band-integrated relation is not of the single-band form). NumPy (n_bands,)."""
    from ..spectrum import solar_irradiance

    res = []
    for b in bands:
        lam = np.linspace(b.lower_nm, b.upper_nm, n_wavelengths + 2)[1:-1]
        w = solar_irradiance(lam)
        w = w / w.sum()
        t = direct_terms([b] * n_wavelengths, wavelength_nm=lam, **kw)
        res.append([float(np.sum(w * np.asarray(getattr(t, k))))
                    for k in ("path", "t_down", "t_up", "s")])
    p, td, tu, s = (np.array(x) for x in zip(*res, strict=True))
    return Terms(path=p, t_down=td, t_up=tu, s=s)


# ----------------------------------------------------------------------------- lookup table

def _cr_weights(x, nodes_first, step, n):
    """Catmull-Rom indices (4,) into a ghost-padded axis of n nodes, and weights (4,)."""
    if n == 1:
        return jnp.array([0]), jnp.ones((1,), dtype=jnp.result_type(x, float))
    t = jnp.clip((x - nodes_first) / step, 0.0, n - 1.0)
    i = jnp.clip(jnp.floor(t), 0, n - 2)
    u = t - i
    u2, u3 = u * u, u * u * u
    w = jnp.stack([(-u3 + 2 * u2 - u) / 2, (3 * u3 - 5 * u2 + 2) / 2,
                   (-3 * u3 + 4 * u2 + u) / 2, (u3 - u2) / 2])
    idx = i.astype(int) + jnp.arange(4)  # padded index: node k sits at k + 1
    return idx, w


def _pad_axis(a, axis):
    """Linear ghost nodes at both ends of an axis of >= 2 nodes (identity for 1 node)."""
    if a.shape[axis] == 1:
        return a
    a = np.moveaxis(a, axis, 0)
    a = np.concatenate([2 * a[:1] - a[1:2], a, 2 * a[-1:] - a[-2:-1]])
    return np.moveaxis(a, 0, axis)


def _interp(table, coords):
    """Tensor-product cubic of a padded table at one point; coords: list of (first, step, n)."""
    out = table
    for x, (first, step, n) in coords:
        idx, w = _cr_weights(x, first, step, n)
        out = jnp.tensordot(w, jnp.take(out, idx, axis=0), axes=1)
    return out


class TermsLUT(eqx.Module):
    """Correction terms tabulated per band over tau_a (band AOD), sun zenith, view zenith and
    relative azimuth (uniform grids in degrees); see the module docstring. Build it with
    :func:`build_lut`; evaluate with :meth:`terms` (jit/vmap/grad-safe)."""

    path: jax.Array        # (nb, nt+2, nsz(+2), nvz(+2), nraa(+2)), ghost-padded
    t_down: jax.Array      # (nb, nt+2, nsz(+2))
    t_up: jax.Array        # (nb, nt+2, nvz(+2))
    s: jax.Array           # (nb, nt+2)
    centre_nm: jax.Array   # (nb,)
    band_names: tuple[str, ...] = eqx.field(static=True)
    tau_axis: tuple[float, float, int] = eqx.field(static=True)
    sz_axis: tuple[float, float, int] = eqx.field(static=True)
    vz_axis: tuple[float, float, int] = eqx.field(static=True)
    raa_axis: tuple[float, float, int] = eqx.field(static=True)
    aerosol: str = eqx.field(static=True)
    pressure_hpa: float = eqx.field(static=True)
    nstr: int = eqx.field(static=True)
    n_wavelengths: int = eqx.field(static=True, default=1)

    def _band(self, k, tau_a, sz, vz, raa):
        ta, sa, va, ra = self.tau_axis, self.sz_axis, self.vz_axis, self.raa_axis
        # the tau axis is uniform in sqrt(tau_a): the terms curve fastest near tau_a = 0
        # (S and T_down bend on the scale of the small Rayleigh depth in the NIR)
        tau_a = jnp.sqrt(jnp.maximum(tau_a, 1e-12))
        p = _interp(self.path[k], [(tau_a, ta), (sz, sa), (vz, va), (raa, ra)])
        td = _interp(self.t_down[k], [(tau_a, ta), (sz, sa)])
        tu = _interp(self.t_up[k], [(tau_a, ta), (vz, va)])
        s = _interp(self.s[k], [(tau_a, ta)])
        return p, td, tu, s

    def terms(self, aod_550, angstrom_exponent, sun_zenith_deg, view_zenith_deg,
              relative_azimuth_deg) -> Terms:
        """Terms (n_bands,) at one atmosphere and geometry (scalars, may be traced)."""
        aod = jnp.asarray(aod_550)
        tau = aod * jnp.exp(-jnp.asarray(angstrom_exponent) * jnp.log(self.centre_nm / 550.0))
        vals = [self._band(k, tau[k], sun_zenith_deg, view_zenith_deg, relative_azimuth_deg)
                for k in range(len(self.band_names))]
        p, td, tu, s = (jnp.stack(v) for v in zip(*vals, strict=True))
        return Terms(path=p, t_down=td, t_up=tu, s=s)

    @property
    def tau_max(self) -> float:
        first, step, n = self.tau_axis
        return (first + step * (n - 1)) ** 2

    def canonical(self) -> TermsLUT:
        """The same table with its single-node geometry axes stripped of their coordinate
        (which :meth:`terms` never reads): exact-geometry tables of different scenes then
        share one compiled program instead of recompiling per scene (the axes are static)."""
        strip = lambda ax: (0.0, 1.0, 1) if ax[2] == 1 else ax
        return dataclasses.replace(self, sz_axis=strip(self.sz_axis),
                                   vz_axis=strip(self.vz_axis), raa_axis=strip(self.raa_axis))

    def covers(self, sz, vz, raa) -> str | None:
        """None if the geometry lies in the table, else a message naming the coordinate."""
        for name, x, (first, step, n) in (("sun_zenith", sz, self.sz_axis),
                                          ("view_zenith", vz, self.vz_axis),
                                          ("relative_azimuth", raa, self.raa_axis)):
            lo, hi = first, first + step * (n - 1)
            if not (lo - 1e-9 <= x <= hi + 1e-9):
                return f"{name}={x} deg outside the table's range [{lo}, {hi}] deg"
        return None


def _axis(values):
    v = np.atleast_1d(np.asarray(values, float))
    if v.size == 1:
        return (float(v[0]), 1.0, 1)
    d = np.diff(v)
    if not np.allclose(d, d[0], rtol=1e-9, atol=1e-12) or d[0] <= 0:
        raise ValueError(f"table nodes {v.tolist()} must be uniform and increasing.")
    return (float(v[0]), float(d[0]), int(v.size))


def build_lut(bands: tuple[Band, ...], *, aerosol="continental", pressure_hpa=1013.25,
              n_tau=31, tau_max=3.0, sun_zenith_deg=(0, 8, 16, 24, 32, 40, 48, 56, 64, 72, 80),
              view_zenith_deg=(0, 10, 20, 30, 40, 50, 60), relative_azimuth_deg=None,
              nstr=8, n_wavelengths=1, alpha_ref=1.3, progress=False) -> TermsLUT:
    """Tabulate the terms (direct solves, float64) for ``bands``.

    Default nodes: tau_a = (k h)^2 for k = 0..n_tau-1, uniform in sqrt(tau_a) up to
    ``tau_max`` = 3 (31 nodes: tau steps 0.003 near 0, 0.115 near 1); sun zenith 0..80 step 8;
    view zenith 0..60 step 10; relative azimuth 0..180 step 15. Pass scalars for an exact
    single-geometry table.

    ``n_wavelengths`` = 1: terms at the band centre. N > 1: each term is the solar-weighted
    (ASTM G173) mean over N wavelengths spread over the band's box response (the same rule as
    :func:`band_integrated_terms`), the aerosol depth across the band following
    ``tau_a(lambda) = tau_a(centre) (lambda / centre)^-alpha_ref``; the table's coordinate stays
    the band-centre aerosol depth, so the error of a wrong alpha_ref is second order."""
    aer = aerosol_type(aerosol)
    if not jax.config.jax_enable_x64:
        raise RuntimeError("build_lut needs jax_enable_x64 (the solver is validated in "
                           "float64); set jax.config.update('jax_enable_x64', True).")
    if not (isinstance(n_tau, int) and n_tau >= 4 and tau_max > 0):
        raise ValueError(f"n_tau={n_tau!r}, tau_max={tau_max!r}: allowed n_tau >= 4, "
                         f"tau_max > 0.")
    u_nodes = np.linspace(0.0, np.sqrt(tau_max), n_tau)
    tau_nodes = u_nodes**2
    raa = np.arange(13) * 15.0 if relative_azimuth_deg is None else relative_azimuth_deg
    ax_t, ax_s, ax_v, ax_r = (_axis(x) for x in (u_nodes, sun_zenith_deg, view_zenith_deg,
                                                  raa))
    tn = np.atleast_1d(np.asarray(tau_nodes, float))
    sz = np.atleast_1d(np.asarray(sun_zenith_deg, float))
    vz = np.atleast_1d(np.asarray(view_zenith_deg, float))
    ra = np.atleast_1d(np.asarray(raa, float))
    if sz.max() > SUN_ZENITH_MAX or sz.min() < 0 or vz.max() > VIEW_ZENITH_MAX or vz.min() < 0:
        raise ValueError(f"table geometry outside [0, {SUN_ZENITH_MAX}] (sun) / "
                         f"[0, {VIEW_ZENITH_MAX}] (view) deg.")
    view_mu = np.cos(np.deg2rad(vz[::-1]))  # the solver wants increasing cosines
    dphi = 180.0 - ra
    T, S = np.meshgrid(tn, np.cos(np.deg2rad(sz)), indexing="ij")
    tabs = {k: [] for k in ("path", "t_down", "t_up", "s")}
    it = bands
    if progress:
        from tqdm import tqdm
        it = tqdm(bands, desc="lookup table", unit="band")
    if not (isinstance(n_wavelengths, int) and n_wavelengths >= 1):
        raise ValueError(f"n_wavelengths={n_wavelengths!r}: allowed an integer >= 1.")
    for b in it:
        if n_wavelengths == 1:
            lams, wts = np.array([b.centre_nm]), np.array([1.0])
        else:
            from ..spectrum import solar_irradiance
            lams = np.linspace(b.lower_nm, b.upper_nm, n_wavelengths + 2)[1:-1]
            wts = solar_irradiance(lams)
            wts = wts / wts.sum()
        acc = None
        for lam, wk in zip(lams, wts, strict=True):
            scale = (lam / b.centre_nm) ** (-alpha_ref)
            r = _solve_many(lam, b.ozone_tau, aer, pressure_hpa, T.ravel() * scale, S.ravel(),
                            view_mu, dphi, nstr)
            acc = [wk * x for x in r] if acc is None else [a + wk * x for a, x in zip(acc, r,
                                                                                       strict=True)]
        p, td, tu, s = acc
        nt, ns = T.shape
        p = p.reshape(nt, ns, ra.size, vz.size)[..., ::-1].transpose(0, 1, 3, 2)
        tabs["path"].append(p)
        tabs["t_down"].append(td.reshape(nt, ns))
        tabs["t_up"].append(tu.reshape(nt, ns, vz.size)[:, 0, ::-1])
        tabs["s"].append(s.reshape(nt, ns)[:, 0])

    def padded(name, axes):
        a = np.stack(tabs[name])
        for ax in axes:
            a = _pad_axis(a, ax)
        return jnp.asarray(a)

    return TermsLUT(path=padded("path", (1, 2, 3, 4)), t_down=padded("t_down", (1, 2)),
                    t_up=padded("t_up", (1, 2)), s=padded("s", (1,)),
                    centre_nm=jnp.asarray([b.centre_nm for b in bands]),
                    band_names=tuple(b.name for b in bands), tau_axis=ax_t, sz_axis=ax_s,
                    vz_axis=ax_v, raa_axis=ax_r, aerosol=aer.name,
                    pressure_hpa=float(pressure_hpa), nstr=int(nstr),
                    n_wavelengths=int(n_wavelengths))


# ----------------------------------------------------------------------------- per pixel

def _bcast(x, ndim):
    """Per-band (nb,) -> (nb, 1, ..., 1) for images laid out (bands, ...)."""
    x = jnp.asarray(x)
    return x.reshape(x.shape + (1,) * (ndim - 1))


def forward(rho_s, terms: Terms):
    """TOA reflectance of surface reflectance ``rho_s`` laid out (bands, ...)."""
    r = jnp.asarray(rho_s)
    nd = r.ndim
    p, t, s = (_bcast(v, nd).astype(r.dtype) for v in (terms.path, terms.t, terms.s))
    return p + t * r / (1.0 - s * r)


@jax.jit
def _invert(rho_toa, p, t, s):
    y = rho_toa - p
    return y / (t + s * y)


def invert(rho_toa, terms: Terms):
    """Surface reflectance from TOA reflectance (bands, ...): ``y / (T + S y)``. NaN stays
    NaN (nodata)."""
    r = jnp.asarray(rho_toa)
    nd = r.ndim
    p, t, s = (_bcast(v, nd).astype(r.dtype) for v in (terms.path, terms.t, terms.s))
    return _invert(r, p, t, s)


@jax.jit
def _invert_sd(rho_toa, p, t, s, noise_sd, cov):
    y = rho_toa - p
    d = t + s * y
    rho = y / d
    g = 1.0 / (d * d)
    j_r = t * g                       # d rho / d rho_toa (= -d rho / d path)
    j_t = -y * g
    j_s = -y * y * g
    jac = (-j_r, j_t, j_s)            # order (path, T, S) of cov
    var = (j_r * noise_sd) ** 2
    for a in range(3):
        for b in range(3):
            var = var + jac[a] * jac[b] * cov[a][b]
    return rho, jnp.sqrt(var)


def invert_with_uncertainty(rho_toa, terms: Terms, *, noise_sd, terms_cov=None):
    """Surface reflectance and its standard deviation (first-order propagation).

    ``noise_sd`` (n_bands,) or scalar: sensor noise of rho_toa. ``terms_cov`` (n_bands, 3, 3):
    posterior covariance of (rho_path, T = T_down T_up, S) per band, e.g. from
    :func:`pmastro.dehaze.terms_covariance`; None for noise only."""
    r = jnp.asarray(rho_toa)
    nd = r.ndim
    nb = r.shape[0]
    dt = r.dtype
    p, t, s = (_bcast(v, nd).astype(dt) for v in (terms.path, terms.t, terms.s))
    ns = _bcast(jnp.broadcast_to(jnp.asarray(noise_sd, dt), (nb,)), nd).astype(dt)
    c = jnp.zeros((nb, 3, 3), dt) if terms_cov is None else jnp.asarray(terms_cov, dt)
    cov = [[_bcast(c[:, a, b], nd) for b in range(3)] for a in range(3)]
    return _invert_sd(r, p, t, s, ns, cov)
