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


def _graded_1d(f, m, dtype):
    """2m nodes and weights on [0, 1] graded quadratically toward ``f`` from both sides:
    x = f - f s^2 on [0, f] and x = f + (1 - f) s^2 on [f, 1], s the m midpoints of [0, 1]
    (weights = the Jacobians 2 f s / m and 2 (1 - f) s / m). It integrates a 1/r point
    singularity at ``f`` with error O(m^-2) instead of the midpoint rule's O(m^-1)."""
    s = (jnp.arange(m, dtype=dtype) + 0.5) / m
    x = jnp.concatenate([f - f * s**2, f + (1 - f) * s**2])
    w = jnp.concatenate([2 * f * s / m, 2 * (1 - f) * s / m])
    return x, w


EMPTY_AT_LIGHT = 1e-3  # sigma_s round a light below this share of the medium's: no peak


def focus_of(scene, camera):
    """Film position (col, row) of the first point light that projects into the image and
    sits in scattering material (its pixels hold the 1/r singularity of single scattering),
    or None.

    A light in an empty cavity (sigma_s within a pixel footprint of it below
    ``EMPTY_AT_LIGHT`` x the largest sigma_s found at 512 points of the medium's bounds) has
    no such peak: the image is smooth there, and rays graded toward the light would only
    crowd where nothing happens (measured on nebula-shell, whose star sits in a cavity with
    density ~1e-15: `python benchmarks/scripts/focus_cavity.py`)."""
    from .lights import PointLight

    proj = getattr(camera, "project", None)
    if proj is None:
        return None
    for li in scene.lights:
        if isinstance(li, PointLight):
            pos = np.asarray(li.position, float)
            p = proj(pos)
            if p is not None and 0 <= p[0] <= camera.width and 0 <= p[1] <= camera.height:
                if _empty_round(scene, camera, pos, p):
                    continue
                return p
    return None


def far_points(medium):
    """512 fixed pseudo-random points in the medium's bounds, where coefficients are sampled
    for the scale that "empty round a light" compares against (:data:`EMPTY_AT_LIGHT`), or
    None where the bounds are missing or infinite."""
    if medium.bounds is None:
        return None
    b = np.asarray(medium.bounds, float)
    if not np.all(np.isfinite(b)):
        return None
    return b[0] + np.random.default_rng(0).random((512, 3)) * (b[1] - b[0])


def _empty_round(scene, camera, pos, film):
    """Whether the medium has (next to) no scatterers within a pixel footprint of ``pos`` (the
    pixels graded toward a focus are those within one pixel of it)."""
    m = scene.medium
    if m is None or not m.scatters:
        return False
    far = far_points(m)
    if far is None:
        return False
    col = int(np.clip(np.floor(film[0]), 0, camera.width - 1))
    row = int(np.clip(np.floor(film[1]), 0, camera.height - 1))
    dtype = camera.origin.dtype
    s_near, s_far = (float(v) for v in _sigma_s_round(m, camera, jnp.asarray(pos, dtype), row,
                                                      col, jnp.asarray(far, dtype)))
    return s_far > 0 and s_near <= EMPTY_AT_LIGHT * s_far


@eqx.filter_jit
def _sigma_s_round(medium, camera, pos, row, col, far):
    """(max sigma_s on a 5^3 lattice of half-width one pixel footprint round ``pos``, max
    sigma_s at the points ``far``)."""
    o, d0, _ = camera.pixel_ray(row, col, 0.0, 0.5)
    _, d1, _ = camera.pixel_ray(row, col, 1.0, 0.5)
    rho = jnp.linalg.norm(pos - o) * jnp.linalg.norm(d1 - d0)
    g = jnp.linspace(-1.0, 1.0, 5, dtype=pos.dtype)
    near = pos[None, :] + rho * jnp.stack(jnp.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    return jnp.max(jax.vmap(medium.sigma_s)(near)), jnp.max(jax.vmap(medium.sigma_s)(far))


def pixel_radiance(scene, camera, integrator, prepared, row, col, key, spp: int, focus=None):
    """Footprint-averaged radiance of one pixel. Where the camera's valid region cuts the
    pixel (the fisheye's circle: ``camera.coverage``), the exact covered fraction times the
    mean over the valid part, with the sub-pixel rule moved onto that part
    (``camera.clip_offsets``), so that the cut adds no sampling error and costs the rule
    none of its order.

    ``focus`` (film (col, row), for deterministic integrators with an even n x n = ``spp``,
    n >= 16): pixels within one pixel of it use the tensor product of :func:`_graded_1d` rules
    graded toward the focus (clamped into the pixel) instead of the n x n midpoint grid.
    """
    dtype = camera.origin.dtype
    k_off, k_int = jax.random.split(key)
    offs = _offsets(spp, integrator.deterministic, k_off, dtype)
    n_off = offs.shape[0]
    wts = jnp.full((n_off,), 1.0 / n_off, dtype)
    n = math.isqrt(n_off)
    if focus is not None and integrator.deterministic and n * n == n_off and n % 2 == 0 \
            and n >= 16:  # below 16 x 16 the plain midpoint grid is as good (measured)
        fc = jnp.asarray(focus, dtype)
        fx = jnp.clip(fc[0] - col, 0.0, 1.0)
        fy = jnp.clip(fc[1] - row, 0.0, 1.0)
        near = (jnp.abs(fc[0] - jnp.clip(fc[0], col, col + 1)) <= 1.0) & (
            jnp.abs(fc[1] - jnp.clip(fc[1], row, row + 1)) <= 1.0)
        xa, wa = _graded_1d(fx, n // 2, dtype)
        xb, wb = _graded_1d(fy, n // 2, dtype)
        ga, gb = jnp.meshgrid(xa, xb, indexing="ij")
        gw = (wa[:, None] * wb[None, :]).ravel()
        offs = jnp.where(near, jnp.stack([ga.ravel(), gb.ravel()], -1), offs)
        wts = jnp.where(near, gw, wts)
    cov = camera.coverage(row, col)
    if cov is not None:  # the rule moved onto the valid part (the fisheye's rim)
        offs, chord = camera.clip_offsets(row, col, offs)
        wts = wts * chord
    keys = jax.random.split(k_int, n_off)

    def one(ab, k):  # the offsets lie in the valid part (clip_offsets): no validity mask
        o, d, _ = camera.pixel_ray(row, col, ab[0], ab[1])
        return integrator.radiance(scene, o, d, k, prepared)

    L = jax.vmap(one)(offs, keys)
    if cov is None:  # every ray valid
        return jnp.tensordot(wts, L, axes=1)
    # exact covered fraction x the chord-weighted mean over the valid part (the coverage then
    # carries no sampling error); a pixel with no valid part is 0 (cov = 0)
    sv = jnp.sum(wts)
    w = jnp.where(sv > 0, wts / jnp.where(sv > 0, sv, 1.0), 1.0 / n_off)
    return cov * jnp.tensordot(w, L, axes=1)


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
def _render_rows(scene, camera, integrator, prepared, rows, key, spp, pixel_batch, focus=None):
    W = camera.width
    cols = jnp.arange(W)
    rr, cc = jnp.meshgrid(rows, cols, indexing="ij")
    ks = jax.random.split(key, rr.size)

    def f(args):
        r, c, k = args
        return pixel_radiance(scene, camera, integrator, prepared, r, c, k, spp, focus)

    # lax.map over chunks of vmapped pixels: memory ~ pixel_batch x per-pixel working set
    out = jax.lax.map(f, (rr.ravel(), cc.ravel(), ks), batch_size=pixel_batch)
    return out.reshape(rr.shape + out.shape[1:])


@eqx.filter_jit
def _render_rows_sharded(objs, rows, keyd, spp, pixel_batch, mesh, focus=None):
    """One batch of rows per device: ``rows`` (n_dev, R) and raw keys ``keyd`` (n_dev, ...)
    sharded over the mesh axis ``"d"``; every device runs exactly the single-device program of
    :func:`_render_rows` on its batch, so the image is the same as on one device."""
    from jax.sharding import PartitionSpec as P

    dyn, static = eqx.partition(objs, eqx.is_array)

    def body(dyn, rows, keyd):
        scene, camera, integrator, prepared = eqx.combine(dyn, static)
        k = jax.random.wrap_key_data(keyd[0])
        return _render_rows(scene, camera, integrator, prepared, rows[0], k, spp,
                            pixel_batch, focus)[None]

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
           passes: int = 1, progress: bool = False, pixel_batch: int | None = None, devices=None,
           checkpoint=None, fingerprint: str = "", focus=None,
           focus_spp: int | None = None, prepared=None) -> np.ndarray:
    """Render to a float NumPy image ``[height, width, n_wl]``.

    Rows are rendered in batches (bounded memory; ``pixel_batch`` pixels are vmapped at once,
    by default as many as keep ~8192 camera rays in flight); Monte Carlo integrators can
    split ``spp`` over ``passes`` progressive passes (their average is returned).
    ``progress=True`` shows a progress bar over batches x passes.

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

    ``focus`` ("lights", or a film position (col, row)): deterministic integrators integrate
    the pixels next to it with sub-pixel nodes graded toward it (see :func:`pixel_radiance`;
    "lights" = the first point light seen by the camera, whose pixels hold a 1/r singularity).
    ``focus_spp`` (an even square): those pixels (at most 4 x 4) are rendered again with that
    many graded sub-pixel rays, so the rest of the image need not pay for them.

    ``prepared``: the output of ``integrator.prepare(scene)`` when the caller already has it
    (``auto.choose`` builds the light cache of its choice while piloting); by default it is
    computed here.
    """
    if not isinstance(spp, (int, np.integer)) or spp < 1:
        raise ValueError(f"spp={spp!r} must be an integer >= 1.")
    if not isinstance(passes, (int, np.integer)) or passes < 1:
        raise ValueError(f"passes={passes!r} must be an integer >= 1.")
    integrator.check(scene)
    key = jax.random.key(0) if key is None else key
    if isinstance(focus, str):
        if focus != "lights":
            raise ValueError(f"focus={focus!r}; allowed: 'lights', a film position (col, row) "
                             "or None.")
        focus = focus_of(scene, camera)
    if focus is not None:
        focus = jnp.asarray(np.asarray(focus, float).reshape(2), camera.origin.dtype)
    if prepared is None:
        prepared = _prepare(integrator, scene)
    H = camera.height
    if rows_per_batch is None:
        rows_per_batch = max(1, min(H, 2048 // max(1, camera.width)))
    if integrator.deterministic:
        passes = 1
    spp_pass = max(1, spp // passes)
    if pixel_batch is None:  # ~8192 camera rays in flight per batch
        pixel_batch = max(1, min(256, 8192 // spp_pass))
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
                                   spp_pass, pixel_batch, focus)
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
                                                      rr, kd, spp_pass, pixel_batch, mesh,
                                                      focus))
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
    img = img / passes
    if focus is not None and focus_spp is not None and integrator.deterministic:
        rr, cc = near_focus(focus, H, camera.width)
        if rr.size:
            img[rr, cc] = np.asarray(_focus_pixels(scene, camera, integrator, prepared,
                                                   jnp.asarray(rr), jnp.asarray(cc), key,
                                                   int(focus_spp), focus))
    return img


def near_focus(focus, H, W):
    """(rows, cols) of the pixels within one pixel of the film position ``focus``."""
    fx, fy = (float(v) for v in np.asarray(focus).reshape(2))
    cols = np.arange(W)
    rows = np.arange(H)
    cn = cols[np.abs(fx - np.clip(fx, cols, cols + 1)) <= 1.0]
    rn = rows[np.abs(fy - np.clip(fy, rows, rows + 1)) <= 1.0]
    r, c = np.meshgrid(rn, cn, indexing="ij")
    return r.ravel(), c.ravel()


@eqx.filter_jit
def _focus_pixels(scene, camera, integrator, prepared, rows, cols, key, spp, focus):
    return jax.lax.map(lambda rc: pixel_radiance(scene, camera, integrator, prepared, rc[0],
                                                 rc[1], key, spp, focus), (rows, cols))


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
