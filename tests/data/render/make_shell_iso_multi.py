"""Regenerates shell_iso_multi_32.npz:
python tests/data/render/make_shell_iso_multi.py 32 128 32 OUT.npz
(path tracing, all orders, isotropic nebula-shell; 32 passes of 128 spp with seeds 1000..1031)."""
import sys
import time

import jax
import numpy as np

from pmastro import media, phase
from pmastro.camera import Perspective
from pmastro.integrators import PathTracer
from pmastro.lights import PointLight
from pmastro.render import render
from pmastro.scene import Scene

n, spp, passes, out = int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3]), sys.argv[4]
dens = np.load("models/nebulae/shell_density.npy")
m = media.Grid(dens, [[-1.0]*3, [1.0]*3], sigma_t=8.0, albedo=0.8, phase=phase.Isotropic())
sc = Scene(m, PointLight([0.0, 0.0, 0.0], 10.0))
cam = Perspective([0, 0, 4.0], [0, 0, 0.0], [0, 1, 0], 30.0, n, n)
imgs = []
t0 = time.time()
for p in range(passes):
    imgs.append(render(sc, cam, PathTracer(64), spp=spp, key=jax.random.key(1000 + p))[..., 0])
    print(p, time.time() - t0, flush=True)
    a = np.stack(imgs)
    se = a.std(0, ddof=1) / np.sqrt(len(a)) if len(a) > 1 else a[0] * 0
    np.savez(out, mean=a.mean(0), stderr=se, passes=len(a), spp_per_pass=spp,
             seconds=time.time() - t0)
