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
def _render_rows_sharded(objs, rows, keyd, spp, pixel_batch, mesh):
    """One batch of rows per device: ``rows`` (n_dev, R) and raw keys ``keyd`` (n_dev, ...)
    sharded over the mesh axis ``"d"``; every device runs exactly the single-device program of
    :func:`_render_rows` on its batch, so the image is the same as on one device."""
    from jax.sharding import PartitionSpec as P

    dyn, static = eqx.partition(objs, eqx.is_array)

    def body(dyn, rows, keyd):
        scene, camera, integrator, prepared = eqx.combine(dyn, static)
        k = jax.random.wrap_key_data(keyd[0])
        return _render_rows(scene, camera, integrator, prepared, rows[0], k, spp,
                            pixel_batch)[None]

    f = jax.shard_map(body, mesh=mesh, in_specs=(P(), P("d"), P("d")), out_specs=P("d"),
                      check_vma=False)
    return f(dyn, rows, keyd)


def _fingerprint(camera, integrator, spp, passes, key, rows_per_batch, extra):
    kd = np.asarray(jax.random.key_data(key)).tolist()
    return repr((type(integrator).__name__, camera.height, camera.width, str(camera.origin.dtype),
                 int(spp), int(passes), kd, int(rows_per_batch), extra))


@eqx.filter_jit
def _prepare(integrator, scene):
    return integrator.prepare(scene)


def render(scene, camera, integrator, *, spp: int = 1, key=None, rows_per_batch: int | None = None,
           passes: int = 1, progress: bool = False, pixel_batch: int = 256, devices=None,
           checkpoint=None, fingerprint: str = "") -> np.ndarray:
    """Render to a float NumPy image ``[height, width, n_wl]``.

    Rows are rendered in batches (bounded memory); Monte Carlo integrators can split ``spp`` over
    ``passes`` progressive passes (their average is returned). ``progress=True`` shows a
    progress bar over batches x passes.

    ``devices`` ("all", a count, or a list of jax devices) shards the row batches over devices
    with ``jax.shard_map``: each device renders whole batches with the single-device program and
    the same keys, so the image equals the single-device one (bitwise for deterministic
    integrators; same seed, same image for Monte Carlo). Across hosts, call
    ``jax.distributed.initialize`` first; ``jax.devices()`` then lists every host's devices.

    ``checkpoint`` (a path, ``.npz``): after every completed pass the running sum and the pass
    count are written atomically; a later call with the same path and the same settings
    (``fingerprint`` lets the caller add e.g. a hash of the scene spec) resumes after the last
    completed pass, so an interrupted render loses at most the pass in flight and never counts a
    pass twice. The file is kept; delete it to start over.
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
    if devices is None:
        mesh = None
    else:
        from .parallel import device_mesh

        mesh = device_mesh(devices)
    batches = [np.arange(s, min(H, s + rows_per_batch)) for s in range(0, H, rows_per_batch)]
    # pad the last batch so every batch has one shape (one compilation)
    padded = [np.concatenate([b, np.full(rows_per_batch - b.size, b[-1])]) for b in batches]
    img, start = None, 0
    fp = _fingerprint(camera, integrator, spp_pass, passes, key, rows_per_batch, fingerprint)
    if checkpoint is not None:
        img, start = _load_checkpoint(checkpoint, fp)
    total = len(batches) * passes
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=total, initial=len(batches) * start, desc="render", unit="batch")
    for p in range(start, passes):
        kp = jax.random.fold_in(key, p)
        keys = [jax.random.fold_in(kp, int(b[0])) for b in batches]
        parts = []
        if mesh is None:
            for b, rr, kb in zip(batches, padded, keys, strict=True):
                out = _render_rows(scene, camera, integrator, prepared, jnp.asarray(rr), kb,
                                   spp_pass, pixel_batch)
                parts.append(np.asarray(out)[: b.size])
                if bar is not None:
                    bar.update(1)
        else:
            n_dev = mesh.devices.size
            for g in range(0, len(batches), n_dev):
                idx = list(range(g, min(g + n_dev, len(batches))))
                idx += [idx[-1]] * (n_dev - len(idx))  # idle devices repeat the last batch
                rr = jnp.asarray(np.stack([padded[i] for i in idx]))
                kd = jnp.stack([jax.random.key_data(keys[i]) for i in idx])
                out = np.asarray(_render_rows_sharded((scene, camera, integrator, prepared),
                                                      rr, kd, spp_pass, pixel_batch, mesh))
                for j, i in enumerate(sorted(set(idx))):
                    parts.append(out[j][: batches[i].size])
                if bar is not None:
                    bar.update(len(set(idx)))
        frame = np.concatenate(parts, 0)
        img = frame if img is None else img + frame
        if checkpoint is not None:
            _save_checkpoint(checkpoint, fp, img, p + 1)
    if bar is not None:
        bar.close()
    return img / passes


def _load_checkpoint(path, fp):
    import pathlib

    path = pathlib.Path(path)
    if not path.exists():
        return None, 0
    try:
        with np.load(path, allow_pickle=False) as z:
            saved_fp, done, acc = str(z["fingerprint"]), int(z["passes_done"]), z["sum"]
    except (OSError, ValueError, KeyError) as e:
        raise ValueError(f"checkpoint {path} is unreadable ({e}); delete it to start over.") from e
    if saved_fp != fp:
        raise ValueError(f"checkpoint {path} belongs to a different render (settings differ); "
                         "delete it or pass another path.")
    return acc, done


def _save_checkpoint(path, fp, acc, done):
    from .io import atomic_path

    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        np.savez(fh, fingerprint=np.array(fp), passes_done=np.array(done), sum=acc)
