"""Dehazing a GeoTIFF larger than memory, tile by tile, with Dask.

The job is the one of :func:`pmastro.dehaze.dehaze`, split so that no step holds the image:

1. **Windowed reads.** The input is read window by window through tifffile's zarr store
   (:class:`._io.GeoTiffWindows`); only the TIFF tiles or strips a window touches are decoded.
   :func:`box_array` is a Dask array (``n_bands + 2``, H, W), chunked ``tile x tile``, of the
   dark-object inputs: the 3x3 box mean of each band (NaN/invalid pixels filled with 0), the
   mask of pixels whose 3x3 neighbourhood is all valid, and the output flags. Each chunk reads
   its window with a one-pixel halo (edge-replicated at the image border, which is
   ``mode="nearest"``), so it equals the whole-image filter of
   :func:`pmastro.dehaze.dark_statistics` bit for bit (both use
   :func:`._estimate.box_mean`, whose value at a pixel does not depend on the array around
   it; scipy's running-sum filter differed by ~1e-16, which the emcee chain amplified to
   5.6e-4 in AOD on a 2048^2 scene).
2. **One scene-wide atmosphere.** The dark-object statistic (per band, the ``percentile``-th
   percentile of the box mean over the valid mask) is computed *exactly* with Dask tree
   reductions (:func:`dark_statistics_tiled`): a pass for the count, minimum and maximum, then a
   65536-bin histogram locates the one or two order statistics that numpy's ``linear``
   percentile interpolates between, and a last pass collects only the values of those bins
   (refined again if a bin holds more than 2**21 values, at most 4 times) and interpolates them
   exactly as :func:`numpy.percentile` does. The posterior of (AOD550, alpha) then comes from
   :func:`pmastro.dehaze.estimate_atmosphere` given that statistic, as in the untiled path.
3. **Per-tile inversion, windowed writes.** Every tile is inverted with the same posterior-mean
   terms and covariance, pixel by pixel, so the output has no seam by construction. Tiles are
   computed by Dask in batches of 2 x workers and streamed, in file order, into tiled zlib
   GeoTIFFs (tifffile writes from a generator). All outputs go to temporary files that
   replace the final names only when everything is written (nothing is left behind on failure
   or Ctrl-C; a SIGKILL can leave a hidden ``.NAME.PID.staged.tif``, never a final name).

Peak memory is a few batches of ``(n_bands + 2) x tile x tile`` float64 arrays, independent
of the image size (plus the percentile candidates, usually far below 2**21 values per band,
and the decimated preview). The output reflectance is planar (bands, rows, cols) as in the
untiled path, so each band is inverted and written in turn (the inversion is per band).
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
from pathlib import Path

import numpy as np

from ._estimate import DarkStats, estimate_atmosphere
from ._io import GeoTiffWindows, TiledScene, output_paths, preview_rgb
from ._model import Terms, build_lut, check_geometry, invert_with_uncertainty

__all__ = ["AUTO_TILE_PIXELS", "DEFAULT_TILE", "check_tile", "box_array",
           "dark_statistics_tiled", "exact_percentile", "dehaze_tiled"]

SMOOTH = 3                 # the box size of pmastro.dehaze.dark_statistics (its default)
DEFAULT_TILE = 1024
AUTO_TILE_PIXELS = 4096 * 4096   # `pmastro dehaze` goes tiled above this many pixels
NBINS = 2**16
CAP = 2**21                # most percentile candidates collected per band
MAX_LEVELS = 4


def check_tile(tile) -> int:
    """``--tile``: 0 (untiled) or a multiple of 16 (a TIFF tile side) from 64 to 16384."""
    if isinstance(tile, bool) or not isinstance(tile, (int, np.integer)):
        raise ValueError(f"--tile={tile!r}: allowed 0 (untiled) or a multiple of 16 in "
                         f"[64, 16384].")
    t = int(tile)
    if t != 0 and not (64 <= t <= 16384 and t % 16 == 0):
        raise ValueError(f"--tile={t}: allowed 0 (untiled) or a multiple of 16 in "
                         f"[64, 16384].")
    return t


# ----------------------------------------------------------------------------- chunks

def _box_block(scene: TiledScene, r0, r1, c0, c1) -> np.ndarray:
    """(nb + 2, r1 - r0, c1 - c0): box means, all-valid-neighbourhood mask, flags."""
    from ._estimate import box_mean

    nb, h_img, w_img = scene.shape
    h = SMOOTH // 2
    a0, a1, b0, b1 = max(r0 - h, 0), min(r1 + h, h_img), max(c0 - h, 0), min(c1 + h, w_img)
    toa, sat = scene.window(a0, a1, b0, b1)
    finite = np.all(np.isfinite(toa), axis=0)
    ok = finite & ~sat
    pad = ((h - (r0 - a0), h - (a1 - r1)), (h - (c0 - b0), h - (b1 - c1)))
    toa = np.pad(toa, ((0, 0), *pad), mode="edge")
    ok = np.pad(ok, pad, mode="edge")
    # the same operations as dark_statistics on the whole image
    okf = box_mean(ok.astype(float), SMOOTH) > 1 - 1e-9
    sm = box_mean(np.where(ok[None], toa, 0.0), SMOOTH)
    inner = (slice(h, h + r1 - r0), slice(h, h + c1 - c0))
    fin = finite[r0 - a0:r1 - a0, c0 - b0:c1 - b0]
    st = sat[r0 - a0:r1 - a0, c0 - b0:c1 - b0]
    flags = (~fin).astype(np.uint8) | (st.astype(np.uint8) << 1)
    return np.concatenate([sm[:, inner[0], inner[1]], okf[None, inner[0], inner[1]],
                           flags[None].astype(np.float64)])


def _grid(n, tile):
    return [(i, min(i + tile, n)) for i in range(0, n, tile)]


def box_array(scene: TiledScene, tile: int):
    """Dask array (nb + 2, H, W) float64, chunks (nb + 2, tile, tile): per band the 3x3 box
    mean of the TOA reflectance (invalid pixels as 0), then the mask (1.0) of pixels whose 3x3
    neighbourhood is valid (finite, not saturated), then the flags (1 nodata, 2 saturated)."""
    import dask
    import dask.array as da

    nb, h, w = scene.shape
    blk = dask.delayed(_box_block, pure=False)
    rows = [[da.from_delayed(blk(scene, r0, r1, c0, c1), shape=(nb + 2, r1 - r0, c1 - c0),
                             dtype=np.float64) for c0, c1 in _grid(w, tile)]
            for r0, r1 in _grid(h, tile)]
    return da.block([rows])


# ----------------------------------------------------------------------------- percentile

def _lerp(a, b, t):
    """numpy's linear-percentile interpolation, operation for operation."""
    d = b - a
    return b - d * (1 - t) if t >= 0.5 else a + d * t


def _ranks(n, percentile):
    """numpy ``method="linear"``: the order statistics and weight of the percentile."""
    q = np.true_divide(percentile, 100)
    virtual = (n - 1) * q
    prev = int(np.floor(virtual))
    if virtual >= n - 1:
        return n - 1, n - 1, virtual - np.floor(virtual)
    nxt = prev + 1
    return prev, nxt, virtual - prev


def _bins(v, a, b):
    if not b > a:
        return np.zeros(v.shape, np.int64)
    return np.clip(np.floor((v - a) * (NBINS / (b - a))), 0, NBINS - 1).astype(np.int64)


def _select(v, levels):
    keep = np.ones(v.shape, bool)
    for a, b, i0, i1 in levels:
        idx = _bins(v, a, b)
        keep &= (idx >= i0) & (idx <= i1)
    return v[keep]


@dataclasses.dataclass
class _Rank:
    n: int
    lo: float
    hi: float
    prev: int
    nxt: int
    gamma: float
    rng: tuple[float, float]
    levels: list = dataclasses.field(default_factory=list)
    below: int = 0
    collect: bool = False
    value: float | None = None


def _tree_reduce(parts, combine, num_workers):
    import dask

    comb = dask.delayed(combine, pure=False)
    while len(parts) > 1:
        parts = [comb(parts[i], parts[i + 1]) if i + 1 < len(parts) else parts[i]
                 for i in range(0, len(parts), 2)]
    return dask.compute(parts[0], scheduler="threads", num_workers=num_workers)[0]


def exact_percentile(chunks, percentile, *, num_workers=None) -> np.ndarray:
    """Per band, ``np.percentile(values, percentile)`` (method ``linear``) of values spread
    over chunks, bit for bit, without gathering them. ``chunks``: arrays or Dask delayed
    objects, each (nb, m_i): the values of that chunk per band. Three passes or more over the
    chunks (see the module docstring)."""
    import dask

    parts = [dask.delayed(np.asarray)(c) for c in chunks]
    first = _tree_reduce([dask.delayed(_stats)(p) for p in parts], _combine_stats, num_workers)
    n, lo, hi = first
    return _finish_percentiles(parts, n, lo, hi, percentile, num_workers, lambda p: p)


def _stats(vals):
    """vals (nb, m) -> (m, min (nb,), max (nb,))."""
    m = vals.shape[1]
    if m == 0:
        inf = np.full(vals.shape[0], np.inf)
        return 0, inf, -inf
    return m, vals.min(axis=1), vals.max(axis=1)


def _combine_stats(x, y):
    return x[0] + y[0], np.minimum(x[1], y[1]), np.maximum(x[2], y[2])


def _finish_percentiles(parts, n, lo, hi, percentile, num_workers, values_of):
    """Histogram / collect passes over ``parts`` (delayed), ``values_of(part) -> (nb, m)``."""
    import dask

    nb = len(lo)
    ranks = []
    for b in range(nb):
        p, q, g = _ranks(n, percentile)
        r = _Rank(n=n, lo=float(lo[b]), hi=float(hi[b]), prev=p, nxt=q, gamma=float(g),
                  rng=(float(lo[b]), float(hi[b])))
        if not r.hi > r.lo:  # every value is the same
            r.value = r.lo
        ranks.append(r)

    def op(part, plan):
        vals = values_of(part)
        out = {}
        for b, (kind, levels, rng) in plan.items():
            v = _select(vals[b], levels)
            out[b] = v if kind == "collect" else np.bincount(_bins(v, *rng), minlength=NBINS)
        return out

    def comb(x, y):
        return {b: (np.concatenate([x[b], y[b]]) if plan_kinds[b] == "collect" else x[b] + y[b])
                for b in x}

    while any(r.value is None for r in ranks):
        plan = {b: ("collect" if r.collect else "hist", list(r.levels), r.rng)
                for b, r in enumerate(ranks) if r.value is None}
        plan_kinds = {b: k for b, (k, _, _) in plan.items()}
        res = _tree_reduce([dask.delayed(op)(p, plan) for p in parts], comb, num_workers)
        for b, kind in plan_kinds.items():
            r = ranks[b]
            if kind == "collect":
                x = np.sort(res[b])
                vp, vn = x[r.prev - r.below], x[r.nxt - r.below]
                r.value = float(_lerp(vp, vn, r.gamma))
                continue
            counts = res[b]
            cum = r.below + np.cumsum(counts)
            bp = int(np.searchsorted(cum, r.prev, side="right"))
            bn = int(np.searchsorted(cum, r.nxt, side="right"))
            start = r.below if bp == 0 else int(cum[bp - 1])
            selected = int(cum[bn]) - start
            r.levels.append((r.rng[0], r.rng[1], bp, bn))
            r.below = start
            width = (r.rng[1] - r.rng[0]) / NBINS
            new = (r.rng[0] + bp * width, r.rng[0] + (bn + 1) * width)
            if selected <= CAP or len(r.levels) >= MAX_LEVELS or not new[1] > new[0]:
                r.collect = True
            else:
                r.rng = new
    return np.array([r.value for r in ranks])


def _dark_values(blk):
    """A box_array chunk -> the box means of the valid mask (nb, m)."""
    okf = blk[-2] > 0.5
    return blk[:-2][:, okf]


def dark_statistics_tiled(box, *, noise_sd=0.0, percentile=1.0,
                          num_workers=None) -> DarkStats:
    """:func:`pmastro.dehaze.dark_statistics` (``smooth=3``) from :func:`box_array` chunks,
    through Dask reductions; the percentile is exact (see :func:`exact_percentile`)."""
    import dask

    parts = list(box.to_delayed().ravel())
    n, lo, hi = _tree_reduce([dask.delayed(lambda b: _stats(_dark_values(b)))(p)
                              for p in parts], _combine_stats, num_workers)
    return _dark_from(parts, n, lo, hi, noise_sd, percentile, num_workers)


def _dark_from(parts, n, lo, hi, noise_sd, percentile, num_workers) -> DarkStats:
    if n < 100:
        raise ValueError(f"only {n} valid pixels: too few to estimate the atmosphere "
                         f"(need >= 100).")
    vals = _finish_percentiles(parts, n, lo, hi, percentile, num_workers, _dark_values)
    nsd = np.broadcast_to(np.asarray(noise_sd, float), vals.shape) / SMOOTH
    return DarkStats(value=vals, sigma_obs=np.array(nsd, float), n_valid=int(n))


# ----------------------------------------------------------------------------- writing

def _tiff_writer(path, tiles, shape, dtype, tile, *, geotags, description, nodata=None):
    import tifffile

    tags = list(geotags)
    if nodata is not None:
        tags.append((42113, 2, 0, str(nodata), True))
    if len(shape) == 3 and shape[0] == 1:
        shape = shape[1:]
    planar = "separate" if len(shape) == 3 else None
    tifffile.imwrite(path, tiles, shape=shape, dtype=dtype, tile=(tile, tile),
                     photometric="minisblack", planarconfig=planar, compression="zlib",
                     description=description, extratags=tags, metadata=None)


def _invert_tile(scene, flags_reader, b, r0, r1, c0, c1, terms_b, cov_b, noise_sd):
    import jax.numpy as jnp

    toa, _ = scene.window(r0, r1, c0, c1, bands=[b])
    nod = (flags_reader.read(r0, r1, c0, c1)[0] & 1) > 0
    a, s = invert_with_uncertainty(jnp.asarray(toa.astype(np.float32)), terms_b,
                                   noise_sd=noise_sd, terms_cov=cov_b)
    a = np.array(a[0])
    s = np.array(s[0])
    a[nod] = np.nan
    s[nod] = np.nan
    return a, s, toa[0]


# ----------------------------------------------------------------------------- the job

def dehaze_tiled(scene: TiledScene, bands, geometry, output, *, tile=DEFAULT_TILE,
                 noise_sd=0.002, aerosol="continental", pressure_hpa=1013.25, n_steps=600,
                 method="grid", seed=0, use=None, percentile=1.0, n_wavelengths=5, lut=None,
                 summary=None, preview=None, say=None, num_workers=None):
    """Dehaze a :class:`._io.TiledScene` into GeoTIFF outputs, tile by tile.

    Writes OUTPUT, OUTPUT_sigma, OUTPUT_flags (tiled zlib GeoTIFFs, planar, the layout of the
    untiled path) and OUTPUT_atmosphere.json from ``summary(post, lut, counts) -> dict`` (counts:
    ``n_nodata_pixels``, ``n_saturated_pixels``); ``preview`` = (path, rgb band indices) for a
    before/after PNG decimated to at most 2048 pixels a side. Everything is staged and moved in
    place at the end. Returns (posterior, lut, paths, counts)."""
    say = say or (lambda *a: None)
    tile = check_tile(tile)
    if tile == 0:
        raise ValueError("--tile=0 means untiled: dehaze_tiled needs a tile size.")
    paths = output_paths(output)
    if paths["sr"].suffix.lower() not in (".tif", ".tiff"):
        raise ValueError(f"output {str(output)!r}: tiled processing writes GeoTIFF; allowed "
                         f"extensions .tif/.tiff (use --tile 0 for .exr).")
    geo = check_geometry(*geometry)
    nb, h, w = scene.shape
    names = [b.name for b in bands]
    staged: list[tuple[Path, Path]] = []
    readers = []

    def stage(final: Path) -> Path:
        tmp = final.parent / f".{final.name}.{os.getpid()}.staged{final.suffix}"
        staged.append((tmp, final))
        return tmp

    try:
        if lut is None:
            lut = build_lut(bands, aerosol=aerosol, pressure_hpa=pressure_hpa,
                            sun_zenith_deg=geo[0], view_zenith_deg=geo[1],
                            relative_azimuth_deg=geo[2], progress=False,
                            n_wavelengths=n_wavelengths)
        box = box_array(scene, tile)
        nby, nbx = box.numblocks[1], box.numblocks[2]
        # tiles computed at once in the ordered passes: bounds memory for any image width
        batch = 2 * (num_workers or os.cpu_count() or 1)
        import dask

        # pass 1, in file order: flags tiles, counts, and the dark-object count/min/max
        acc = {"n": 0, "lo": np.full(nb, np.inf), "hi": np.full(nb, -np.inf), "nodata": 0,
               "saturated": 0}

        def flag_tiles():
            for i in range(nby):
                for j0 in range(0, nbx, batch):
                    yield from flag_batch(i, range(j0, min(j0 + batch, nbx)))
                say(f"  pass 1 (flags, dark-object range): tile row {i + 1}/{nby}")

        def flag_batch(i, js):
            blocks = dask.compute(*[box.blocks[:, i, j] for j in js], scheduler="threads",
                                  num_workers=num_workers)
            for blk in blocks:
                fl = blk[-1].astype(np.uint8)
                n, lo, hi = _stats(_dark_values(blk))
                acc["n"] += n
                acc["lo"] = np.minimum(acc["lo"], lo)
                acc["hi"] = np.maximum(acc["hi"], hi)
                acc["nodata"] += int((fl & 1).sum())
                acc["saturated"] += int(((fl & 2) > 0).sum())
                yield fl

        say(f"tiled: {nby}x{nbx} tiles of {tile} px")
        flags_tmp = stage(paths["flags"])
        _tiff_writer(flags_tmp, flag_tiles(), (h, w), np.uint8, tile, geotags=scene.geotags,
                     description="flags: 1 nodata, 2 saturated")
        n_finite = h * w - acc["nodata"]
        if n_finite < 100:
            raise ValueError(f"only {n_finite} valid pixels in {scene.source}.")
        dark = _dark_from(list(box.to_delayed().ravel()), acc["n"], acc["lo"], acc["hi"],
                          noise_sd, percentile, num_workers)
        say("  dark objects: " + ", ".join(f"{v:.5f}" for v in dark.value))
        post = estimate_atmosphere(None, lut, bands, geo, noise_sd=noise_sd, n_steps=n_steps,
                                   method=method,
                                   n_burn=min(200, n_steps // 3), seed=seed, use=use,
                                   percentile=percentile, dark=dark)
        counts = {"n_nodata_pixels": acc["nodata"], "n_saturated_pixels": acc["saturated"]}

        flags_reader = GeoTiffWindows(flags_tmp)
        readers.append(flags_reader)
        import jax.numpy as jnp

        def terms_of(b):
            t = post.terms
            return (Terms(path=t.path[b:b + 1], t_down=t.t_down[b:b + 1],
                          t_up=t.t_up[b:b + 1], s=t.s[b:b + 1]),
                    jnp.asarray(post.terms_cov[b:b + 1]))

        dec = max(1, -(-max(h, w) // 2048))
        prev_idx = None if preview is None else list(preview[1])
        if prev_idx is not None:
            shp = (nb, -(-h // dec), -(-w // dec))
            prev_toa = np.full(shp, np.nan)
            prev_sr = np.full(shp, np.nan, np.float32)

        def inverted(which):
            for b in range(nb):
                tb, cb = terms_of(b)
                for i, (r0, r1) in enumerate(_grid(h, tile)):
                    say(f"  {('reflectance', 'sigma')[which]}: band {b + 1}/{nb}, tile row "
                        f"{i + 1}/{nby}")
                    cols = _grid(w, tile)
                    for k0 in range(0, len(cols), batch):
                        yield from invert_batch(which, b, tb, cb, r0, r1,
                                                cols[k0:k0 + batch])

        def invert_batch(which, b, tb, cb, r0, r1, cols):
            inv = dask.delayed(_invert_tile, pure=False)
            row = dask.compute(*[inv(scene, flags_reader, b, r0, r1, c0, c1, tb, cb, noise_sd)
                                 for c0, c1 in cols], scheduler="threads",
                               num_workers=num_workers)
            for (c0, _), (a, s, toa) in zip(cols, row, strict=True):
                if which == 0 and prev_idx is not None and b in prev_idx:
                    rs, cs = (-r0) % dec, (-c0) % dec
                    sl = np.s_[b, (r0 + rs) // dec:, (c0 + cs) // dec:]
                    ta, sa = toa[rs::dec, cs::dec], a[rs::dec, cs::dec]
                    prev_toa[sl][:ta.shape[0], :ta.shape[1]] = ta
                    prev_sr[sl][:sa.shape[0], :sa.shape[1]] = sa
                yield a if which == 0 else s

        desc = {"bands": names}
        _tiff_writer(stage(paths["sr"]), inverted(0), (nb, h, w), np.float32, tile,
                     geotags=scene.geotags, nodata="nan",
                     description=json.dumps({**desc, "content": "surface reflectance (0-1)"}))
        _tiff_writer(stage(paths["sigma"]), inverted(1), (nb, h, w), np.float32, tile,
                     geotags=scene.geotags, nodata="nan",
                     description=json.dumps({**desc, "content": "surface reflectance 1-sigma"}))
        doc = summary(post, lut, counts) if summary is not None else {**post.summary(), **counts}
        stage(paths["json"]).write_text(json.dumps(doc, indent=1) + "\n")
        if preview is not None:
            preview_rgb(prev_toa, prev_sr, prev_idx, stage(Path(preview[0])))
        for r in readers:
            r.close()
        readers.clear()
        for tmp, final in staged:
            os.replace(tmp, final)
    except BaseException:
        for r in readers:
            with contextlib.suppress(Exception):
                r.close()
        for tmp, _ in staged:
            with contextlib.suppress(OSError):
                os.unlink(tmp)
        raise
    return post, lut, paths, counts

