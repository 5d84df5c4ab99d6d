"""Batches over devices: ``sharded_map`` splits the leading axis of a mapped function over the
available devices with ``jax.shard_map`` (plane-parallel columns, likelihood evaluations of
walkers, any per-item function). Rendering shards its row batches the same way
(``render(..., devices=...)``).

On one host the devices are its accelerators (or, for testing on a CPU,
``XLA_FLAGS=--xla_force_host_platform_device_count=N`` set before JAX starts). Across hosts,
every process calls ``jax.distributed.initialize(coordinator_address, num_processes,
process_id)`` first; ``jax.devices()`` then lists all hosts' devices and the same code runs
unchanged (each process must pass the same global inputs). See examples/multihost.py.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh
from jax.sharding import PartitionSpec as P

__all__ = ["device_mesh", "sharded_map"]


def device_mesh(devices="all") -> Mesh:
    """A 1-D mesh (axis ``"d"``) over ``devices``: "all", a count (the first n), or a list."""
    avail = jax.devices()
    if isinstance(devices, str):
        if devices != "all":
            raise ValueError(f"devices={devices!r}: allowed 'all', an int or a list of devices.")
        devs = avail
    elif isinstance(devices, (int, np.integer)):
        if not 1 <= devices <= len(avail):
            raise ValueError(f"devices={devices}: allowed 1..{len(avail)} (available devices).")
        devs = avail[: int(devices)]
    else:
        devs = list(devices)
        if not devs:
            raise ValueError("devices=[]: give at least one device.")
    return Mesh(np.array(devs), ("d",))


@eqx.filter_jit
def _run(fn, mesh, args):
    """One group: args (n_dev, chunk, ...) sharded over ``"d"``; each device vmaps ``fn`` over
    its chunk with the same program whatever the number of devices."""
    def body(*a):
        out = jax.vmap(fn)(*jax.tree_util.tree_map(lambda x: x[0], a))
        return jax.tree_util.tree_map(lambda y: y[None], out)

    specs = tuple(jax.tree_util.tree_map(lambda _: P("d"), x) for x in args)
    return jax.shard_map(body, mesh=mesh, in_specs=specs, out_specs=P("d"),
                         check_vma=False)(*args)


def sharded_map(fn, *args, devices="all", chunk: int = 1):
    """``fn`` over the leading (batch) axis of ``args``, the batch split over devices.

    Every array leaf of ``args`` is batched along axis 0 (same length n). The items are cut into
    chunks of ``chunk`` (the last padded by repeating the last item; padding results are
    dropped); each device computes whole chunks with ``vmap(fn)``, one chunk per device per
    step, so every chunk runs the same program whatever the number of devices and the result is
    bitwise the same on 1 or N devices. ``chunk=1`` (default) computes one item at a time, which
    for the plane-parallel solver is also the fastest on a CPU (a vmapped batch's working set
    leaves the cache); a larger chunk vectorises items whose work is tiny.
    ``fn`` is a static argument of a jitted function: pass the same function object each call
    (not a fresh lambda) to reuse the compilation. Returns NumPy arrays, batch axis first.
    """
    mesh = device_mesh(devices)
    if not isinstance(chunk, (int, np.integer)) or chunk < 1:
        raise ValueError(f"chunk={chunk!r}: allowed an integer >= 1.")
    leaves = jax.tree_util.tree_leaves(args)
    if not leaves:
        raise ValueError("sharded_map needs at least one array argument to batch over.")
    n = leaves[0].shape[0]
    for x in leaves:
        if x.ndim == 0 or x.shape[0] != n:
            raise ValueError(f"sharded_map: every argument needs the batch axis first with "
                             f"length {n}; got shape {x.shape}.")
    n_dev = mesh.devices.size
    step = n_dev * int(chunk)
    pad = (-n) % step
    if pad:
        args = jax.tree_util.tree_map(
            lambda x: jnp.concatenate([x, jnp.repeat(x[-1:], pad, axis=0)]), args)
    outs = []
    for g in range(0, n + pad, step):
        grp = jax.tree_util.tree_map(
            lambda x, g=g: x[g:g + step].reshape((n_dev, int(chunk)) + x.shape[1:]), args)
        out = _run(fn, mesh, grp)
        if jax.process_count() > 1:  # other hosts' shards are not addressable here
            from jax.experimental import multihost_utils

            out = multihost_utils.process_allgather(out, tiled=True)
        outs.append(jax.tree_util.tree_map(
            lambda y: np.asarray(y).reshape((step,) + y.shape[2:]), out))
    return jax.tree_util.tree_map(lambda *y: np.concatenate(y)[:n], *outs)
