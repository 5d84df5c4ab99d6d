"""``pmastro demo``: a transmittance and phase-function table for a built-in default scene.

The scene: the nebula-shell grid (64^3, sigma_t = 8 density in [-1, 1]^3) seen along rays from
(0, 0, 4); Rayleigh air at 400/550/700 nm; Henyey-Greenstein phase functions.
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
import numpy as np


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="pmastro demo", description=__doc__)
    p.parse_args(argv)
    from . import optics, phase
    from .bench.transmittance import scenes
    from .transmittance import GaussLegendre, RatioTracking, RayMarching

    print("Rayleigh optical depth of air at sea level (Bodhaine et al. 1999):")
    for wl in (400.0, 550.0, 700.0):
        tau = float(optics.rayleigh_optical_depth(wl))
        print(f"  {wl:5.0f} nm   tau = {tau:.4f}   T(zenith) = {np.exp(-tau):.4f}")
    print("\nHenyey-Greenstein phase function p(cos theta) [1/sr]:")
    cos = jnp.array([-1.0, -0.5, 0.0, 0.5, 0.9, 1.0])
    print("  g      " + "".join(f"{float(c):>10.2f}" for c in cos))
    for g in (-0.5, 0.0, 0.6, 0.9):
        vals = jax.vmap(phase.HenyeyGreenstein(g).eval)(cos)
        print(f"  {g:+.2f} " + "".join(f"{float(v):10.4f}" for v in vals))
    grid, o, d, _ = scenes(quick=True)["nebula-shell grid"]
    idx = np.linspace(0, o.shape[0] - 1, 6).astype(int)
    idx[-1] = o.shape[0] // 2 + 8  # a ray through the shell's centre region
    print("\nTransmittance through the nebula-shell grid (rays from (0, 0, 4)):")
    print("  ray   GaussLegendre(64)  RayMarching(64)  RatioTracking(mean of 256)")
    keys = jax.random.split(jax.random.key(0), 256)
    for i in idx:
        gl = float(GaussLegendre(64)(grid, o[i], d[i], 1e9).T[0])
        rm = float(RayMarching(64)(grid, o[i], d[i], 1e9).T[0])
        rt = jax.vmap(lambda k, i=i: RatioTracking()(grid, o[i], d[i], 1e9, k).T[0])(keys)
        print(f"  {int(i):4d}  {gl:17.5f}  {rm:15.5f}  {float(rt.mean()):10.5f} "
              f"+- {float(rt.std() / 16):.5f}")
    return 0
