"""Rendering driver: pixels -> camera rays -> integrator -> image [height, width, n_wl]."""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np


def _offsets(spp: int, deterministic: bool, key, dtype):
    """Sub-pixel offsets (spp, 2): a stratified n x n grid of cell centres for deterministic
    integrators (n = ceil(sqrt(spp))), uniform random for Monte Carlo ones."""
    if deterministic:
        n = max(1, math.isqrt(spp - 1) + 1) if spp > 1 else 1
        c = (jnp.arange(n, dtype=dtype) + 0.5) / n
        a, b = jnp.meshgrid(c, c, indexing="ij")
        return jnp.stack([a.ravel(), b.ravel()], -1)
    return jax.random.uniform(key, (spp, 2), dtype=dtype)


def pixel_radiance(scene, camera, integrator, prepared, row, col, key, spp: int):
    """Footprint-averaged radiance of one pixel."""
    dtype = camera.origin.dtype
    k_off, k_int = jax.random.split(key)
    offs = _offsets(spp, integrator.deterministic, k_off, dtype)
    keys = jax.random.split(k_int, offs.shape[0])

    def one(ab, k):
        o, d, valid = camera.pixel_ray(row, col, ab[0], ab[1])
        L = integrator.radiance(scene, o, d, k, prepared)
        return jnp.where(valid, L, 0.0)

    return jnp.mean(jax.vmap(one)(offs, keys), axis=0)


def render_image(scene, camera, integrator, *, spp: int = 1, key=None, checkpoint: bool = True):
    """Differentiable render as a jnp array ``[height, width, n_wl]`` (traceable; use inside
    ``jax.grad``). Rows are processed by ``lax.map`` with the per-pixel function checkpointed,
    so reverse mode stores one row's worth of residuals at a time."""
    integrator.check(scene)
    key = jax.random.key(0) if key is None else key
    prepared = integrator.prepare(scene)
    H, W = camera.height, camera.width
    cols = jnp.arange(W)

    def pix(args):
        row, col, k = args
        return pixel_radiance(scene, camera, integrator, prepared, row, col, k, spp)

    if checkpoint:
        pix = jax.checkpoint(pix)

    def do_row(args):
        row, krow = args
        ks = jax.random.split(krow, W)
        return jax.vmap(lambda c, k: pix((row, c, k)))(cols, ks)

    rows = jnp.arange(H)
    return jax.lax.map(do_row, (rows, jax.random.split(key, H)))


@eqx.filter_jit
def _render_rows(scene, camera, integrator, prepared, rows, key, spp, pixel_batch):
    W = camera.width
    cols = jnp.arange(W)
    rr, cc = jnp.meshgrid(rows, cols, indexing="ij")
    ks = jax.random.split(key, rr.size)

    def f(args):
        r, c, k = args
        return pixel_radiance(scene, camera, integrator, prepared, r, c, k, spp)

    # lax.map over chunks of vmapped pixels: memory ~ pixel_batch x per-pixel working set
    out = jax.lax.map(f, (rr.ravel(), cc.ravel(), ks), batch_size=pixel_batch)
    return out.reshape(rr.shape + out.shape[1:])


@eqx.filter_jit
def _prepare(integrator, scene):
    return integrator.prepare(scene)


def render(scene, camera, integrator, *, spp: int = 1, key=None, rows_per_batch: int | None = None,
           passes: int = 1, progress: bool = False, pixel_batch: int = 256) -> np.ndarray:
    """Render to a float NumPy image ``[height, width, n_wl]``.

    Rows are rendered in batches (bounded memory); Monte Carlo integrators can split ``spp`` over
    ``passes`` progressive passes (their average is returned; the same seed gives the same image
    for any batch size). ``progress=True`` shows a progress bar over batches x passes.
    """
    if not isinstance(spp, (int, np.integer)) or spp < 1:
        raise ValueError(f"spp={spp!r} must be an integer >= 1.")
    if not isinstance(passes, (int, np.integer)) or passes < 1:
        raise ValueError(f"passes={passes!r} must be an integer >= 1.")
    integrator.check(scene)
    key = jax.random.key(0) if key is None else key
    prepared = _prepare(integrator, scene)
    H = camera.height
    if rows_per_batch is None:
        rows_per_batch = max(1, min(H, 2048 // max(1, camera.width)))
    if integrator.deterministic:
        passes = 1
    spp_pass = max(1, spp // passes)
    batches = [np.arange(s, min(H, s + rows_per_batch)) for s in range(0, H, rows_per_batch)]
    total = len(batches) * passes
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=total, desc="render", unit="batch")
    img = None
    for p in range(passes):
        kp = jax.random.fold_in(key, p)
        parts = []
        for rows in batches:
            # pad the last batch so every batch has one shape (one compilation)
            pad = rows_per_batch - rows.size
            rr = np.concatenate([rows, np.full(pad, rows[-1])]) if pad else rows
            kb = jax.random.fold_in(kp, int(rows[0]))
            out = _render_rows(scene, camera, integrator, prepared, jnp.asarray(rr), kb,
                               spp_pass, pixel_batch)
            parts.append(np.asarray(out)[: rows.size])
            if bar is not None:
                bar.update(1)
        frame = np.concatenate(parts, 0)
        img = frame if img is None else img + frame
    if bar is not None:
        bar.close()
    return img / passes
