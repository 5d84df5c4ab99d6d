"""Peers: dark-object subtraction (Chavez 1988) and the dark channel prior (He et al. 2009),
with the parameters of ../shared/reference/dehaze/README.md. NumPy/SciPy, (bands, H, W)."""

from __future__ import annotations

import numpy as np
from scipy import ndimage

__all__ = ["dark_object_subtraction", "dark_channel_prior", "guided_filter"]


def dark_object_subtraction(toa, *, percentile=0.1, dark_reflectance=0.01):
    """Per band subtract (percentile of the valid pixels - dark_reflectance). NaN kept."""
    a = np.asarray(toa, float)
    out = np.empty_like(a)
    for i, b in enumerate(a):
        v = b[np.isfinite(b)]
        off = np.percentile(v, percentile) - dark_reflectance if v.size else 0.0
        out[i] = b - off
    return out


def _box(x, r):
    return ndimage.uniform_filter(x, size=2 * r + 1, mode="reflect")


def guided_filter(guide, src, radius=60, eps=1e-3):
    """He et al. (2010) guided filter with a grey guide (box filters)."""
    mi, mp = _box(guide, radius), _box(src, radius)
    cov = _box(guide * src, radius) - mi * mp
    var = _box(guide * guide, radius) - mi * mi
    a = cov / (var + eps)
    b = mp - a * mi
    return _box(a, radius) * guide + _box(b, radius)


def dark_channel_prior(rgb, *, patch=15, omega=0.95, t0=0.1, top=0.001, radius=60, eps=1e-3):
    """Dehaze (3, H, W) TOA reflectance in R, G, B order (any order works: the prior is
    symmetric in the channels). NaN pixels are filled for the filters and restored."""
    a = np.asarray(rgb, float)
    bad = ~np.all(np.isfinite(a), axis=0)
    fill = np.where(bad[None], np.nanmedian(a, axis=(1, 2))[:, None, None], a)
    dark = ndimage.minimum_filter(fill.min(axis=0), size=patch, mode="nearest")
    n = max(1, int(top * dark.size))
    idx = np.argpartition(dark.ravel(), -n)[-n:]
    inten = fill.sum(axis=0).ravel()[idx]
    k = idx[np.argmax(inten)]
    airlight = fill.reshape(3, -1)[:, k]
    norm = fill / airlight[:, None, None]
    t = 1.0 - omega * ndimage.minimum_filter(norm.min(axis=0), size=patch, mode="nearest")
    t = guided_filter(fill.mean(axis=0), t, radius, eps)
    t = np.maximum(t, t0)
    out = (fill - airlight[:, None, None]) / t[None] + airlight[:, None, None]
    out[:, bad] = np.nan
    return out
