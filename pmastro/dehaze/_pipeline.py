"""Estimate the atmosphere of one image and invert it: the whole job for arrays."""

from __future__ import annotations

import numpy as np

from ._estimate import AtmospherePosterior, estimate_atmosphere
from ._model import TermsLUT, build_lut, check_geometry, invert_with_uncertainty

__all__ = ["dehaze"]


def dehaze(toa, bands, geometry, *, valid=None, noise_sd=0.002, aerosol="continental",
           pressure_hpa=1013.25, n_steps=600, method="grid", seed=0, use=None, progress=False,
           lut: TermsLUT | None = None, rows_per_tile=256, percentile=1.0,
           n_wavelengths=5, posterior: AtmospherePosterior | None = None
           ) -> tuple[np.ndarray, np.ndarray, AtmospherePosterior, TermsLUT | None]:
    """(bands, H, W) TOA reflectance -> (surface reflectance float32, its 1-sigma float32,
    atmosphere posterior, lookup table). NaN pixels stay NaN. Needs jax_enable_x64 for the
    table (the inversion itself runs in float32).

    ``method``: the atmosphere posterior, "grid" (deterministic quadrature) or "emcee"
    (``n_steps``). ``posterior``: an atmosphere already estimated (e.g. scene-wide by the tiled
    path, for a crop of the scene); only its ``terms`` and ``terms_cov`` are used, and no table
    is built unless ``lut`` is given."""
    import jax.numpy as jnp

    toa = np.asarray(toa)
    geo = check_geometry(*geometry)
    ok = np.all(np.isfinite(toa), axis=0)
    if valid is not None:
        ok = ok & np.asarray(valid, bool)
    if posterior is not None:
        post = posterior
    elif lut is None:
        lut = build_lut(bands, aerosol=aerosol, pressure_hpa=pressure_hpa,
                        sun_zenith_deg=geo[0], view_zenith_deg=geo[1],
                        relative_azimuth_deg=geo[2], progress=progress,
                        n_wavelengths=n_wavelengths)
    if posterior is None:
        post = estimate_atmosphere(toa, lut, bands, geo, valid=ok, noise_sd=noise_sd,
                                   method=method,
                                   n_steps=n_steps, n_burn=min(200, n_steps // 3), seed=seed,
                                   use=use, percentile=percentile)
    h = toa.shape[1]
    sr = np.empty(toa.shape, np.float32)
    sd = np.empty(toa.shape, np.float32)
    it = range(0, h, rows_per_tile)
    if progress and toa.shape[1] * toa.shape[2] > 2**21:
        from tqdm import tqdm
        it = tqdm(it, desc="inversion", unit="tile")
    for r0 in it:
        blk = jnp.asarray(toa[:, r0:r0 + rows_per_tile].astype(np.float32))
        a, b = invert_with_uncertainty(blk, post.terms, noise_sd=noise_sd,
                                       terms_cov=post.terms_cov)
        sr[:, r0:r0 + rows_per_tile] = np.asarray(a)
        sd[:, r0:r0 + rows_per_tile] = np.asarray(b)
    nod = ~np.all(np.isfinite(toa), axis=0)
    sr[:, nod] = np.nan
    sd[:, nod] = np.nan
    return sr, sd, post, lut
