"""Spectra at the interface: the solar spectrum, and spectra -> CIE XYZ -> sRGB via
colour-science (previews). Eager NumPy; never imported by the transport core."""

from __future__ import annotations

import functools

import numpy as np

from ._checks import check_wavelengths


@functools.lru_cache(maxsize=1)
def _astm_g173():
    import pvlib

    s = pvlib.spectrum.get_reference_spectra(standard="ASTM G173-03")
    return s.index.to_numpy(float), s["extraterrestrial"].to_numpy(float)


def solar_irradiance(wavelength_nm, *, bandwidth_nm=None):
    """Extraterrestrial solar spectral irradiance at 1 AU [W m^-2 nm^-1].

    ASTM G173-03 extraterrestrial spectrum (derived from Gueymard 2004 / the SMARTS model), as
    tabulated by pvlib (``pvlib.spectrum.get_reference_spectra``; 280-4000 nm, 0.5-5 nm steps;
    integral 1348 W m^-2 over that range). With ``bandwidth_nm`` the spectrum is averaged over a
    box of that width around each wavelength (what a band of that width sees).
    """
    wl = np.atleast_1d(np.asarray(check_wavelengths("wavelength_nm", wavelength_nm), float))
    x, y = _astm_g173()
    if np.any((wl < x[0]) | (wl > x[-1])):
        raise ValueError(
            f"wavelength_nm={wl.tolist()} outside the solar table's range [{x[0]}, {x[-1]}] nm."
        )
    if bandwidth_nm is None:
        return np.interp(wl, x, y)
    out = []
    for w in wl:
        g = np.linspace(w - bandwidth_nm / 2, w + bandwidth_nm / 2, 64)
        out.append(np.interp(g, x, y).mean())
    return np.asarray(out)


def _cmfs(wavelength_nm):
    import colour

    cmfs = colour.MSDS_CMFS["CIE 1931 2 Degree Standard Observer"]
    wl = np.asarray(wavelength_nm, float)
    return np.stack([np.interp(wl, cmfs.wavelengths, cmfs.values[:, k], left=0.0, right=0.0)
                     for k in range(3)], axis=-1)


def spectral_to_xyz(image, wavelength_nm):
    """Spectral radiance image [..., n_wl] -> CIE 1931 XYZ [..., 3] (Y in radiance units x the
    photopic weighting; trapezoid integration over the given wavelengths). A single wavelength
    maps to grey (X = Y = Z = value)."""
    img = np.asarray(image, float)
    wl = np.atleast_1d(np.asarray(wavelength_nm, float))
    if wl.size == 1:
        return np.repeat(img[..., :1], 3, axis=-1)
    m = _cmfs(wl)  # (n, 3)
    w = np.gradient(wl)  # trapezoid-like weights for uneven spacing
    xyz = np.einsum("...n,nk->...k", img * w, m)
    norm = np.sum(m[:, 1] * w)
    return xyz / max(norm, 1e-300)


def spectral_to_srgb(image, wavelength_nm, *, exposure: float | None = None):
    """Spectral image -> display sRGB in [0, 1] (colour-science's XYZ -> sRGB with the sRGB
    transfer function); ``exposure`` scales linear values (default: 99.5th percentile of Y -> 1)."""
    import colour

    wl = np.atleast_1d(np.asarray(wavelength_nm, float))
    if wl.size == 1:  # monochrome: a grey image, no colour
        v = np.asarray(image, float)[..., :1]
        if exposure is None:
            p = np.percentile(v[np.isfinite(v)], 99.5) if np.any(np.isfinite(v)) else 1.0
            exposure = 1.0 / p if p > 0 else 1.0
        g = colour.cctf_encoding(np.clip(v * exposure, 0, 1), function="sRGB")
        return np.clip(np.repeat(g, 3, axis=-1), 0.0, 1.0)
    xyz = spectral_to_xyz(image, wavelength_nm)
    if exposure is None:
        y = xyz[..., 1]
        p = np.percentile(y[np.isfinite(y)], 99.5) if np.any(np.isfinite(y)) else 1.0
        exposure = 1.0 / p if p > 0 else 1.0
    rgb = colour.XYZ_to_sRGB(np.clip(xyz * exposure, 0, None))
    return np.clip(np.nan_to_num(rgb), 0.0, 1.0)


def linear_srgb(image, wavelength_nm):
    """Spectral image -> linear sRGB [..., 3] (for the EXR's R, G, B channels)."""
    import colour

    xyz = spectral_to_xyz(image, wavelength_nm)
    return colour.XYZ_to_RGB(xyz, colour.RGB_COLOURSPACES["sRGB"], apply_cctf_encoding=False)
