"""Multi-host example: a plane-parallel table over many wavelengths and sun angles, split over
every device of every host.

Run the same command on each host (here 2 hosts; on one machine for a trial, start it twice
with PROCESS_ID=0 and 1 and the same COORDINATOR):

    COORDINATOR=host0:12345 NUM_PROCESSES=2 PROCESS_ID=0 python examples/multihost.py
    COORDINATOR=host0:12345 NUM_PROCESSES=2 PROCESS_ID=1 python examples/multihost.py

jax.distributed.initialize must come before any other JAX call; afterwards jax.devices() lists
all hosts' devices and pmastro.parallel.sharded_map spreads the columns over them. Every process
builds the same inputs; the result is gathered on every process. Run here (2026-12-13) as two
processes on one machine (COORDINATOR=localhost:23456): "2 devices on 2 processes", and all 104
printed rows identical to a one-process run with 2 forced CPU devices. Not run on a real
cluster.
"""

import os

import jax

if int(os.environ.get("NUM_PROCESSES", "1")) > 1:
    jax.distributed.initialize(coordinator_address=os.environ["COORDINATOR"],
                               num_processes=int(os.environ["NUM_PROCESSES"]),
                               process_id=int(os.environ["PROCESS_ID"]))
jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from pmastro.parallel import sharded_map  # noqa: E402
from pmastro.planeparallel import Atmosphere, solve  # noqa: E402

wavelengths = np.linspace(400.0, 900.0, 26)
mu0 = np.array([0.2, 0.5, 0.8, 1.0])
wl, m0 = (a.ravel() for a in np.meshgrid(wavelengths, mu0, indexing="ij"))
atm = Atmosphere(aod_550=0.15)
cols = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *[atm.layers(float(w)) for w in wl])


def terms(layers, mu0):
    s = solve(layers, mu0=mu0, view_mu=jnp.array([0.5, 1.0]), view_dphi_deg=jnp.array([0.0]),
              albedo=0.0, nstr=16)
    return s.path_reflectance[0], s.T_mu0_total, s.S_bottom


path, t_down, sph = sharded_map(terms, cols, jnp.asarray(m0), devices="all")
if jax.process_index() == 0:
    print(f"{len(jax.devices())} devices on {jax.process_count()} processes")
    for w, m, r, t, s in zip(wl, m0, path[:, -1], t_down, sph, strict=True):
        print(f"{w:6.1f} nm  mu0 {m:.1f}  rho_path(nadir) {r:.5f}  T_down {t:.4f}  S {s:.4f}")
