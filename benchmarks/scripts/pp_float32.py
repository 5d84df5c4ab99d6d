"""float32 against float64 for the shared-geometry 40-layer batch (8 wavelengths x 8 mu0):
speed per solve and the largest difference of the outputs.

    python benchmarks/scripts/pp_float32.py [--nstr 8,16]

Runs itself twice in subprocesses (JAX_ENABLE_X64=0 / 1), each printing its timings and saving
its TOA reflectance and BOA diffuse radiance, then compares them (relative, floor 1e-3).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile

import numpy as np


def _worker(x64: bool, nstrs, out_dir):
    import jax

    jax.config.update("jax_enable_x64", x64)

    from pmastro.bench.planeparallel import DPHI, VIEW_MU, _median_time, shared_inputs_40
    from pmastro.planeparallel import solve

    xs, mu0s, alb = shared_inputs_40()

    def med(fn, reps=7):
        return _median_time(fn, (xs, mu0s, alb), reps) / 64

    for n in nstrs:
        def f(lay, m, a, n=n):
            return solve(lay, mu0=m, view_mu=VIEW_MU, view_dphi_deg=DPHI, albedo=a, nstr=n)

        per = jax.vmap(f, in_axes=(None, 0, None))
        sv = jax.jit(jax.vmap(per, in_axes=(0, None, 0)))
        sm = jax.jit(lambda x, m, a, per=per: jax.lax.map(lambda t: per(t[0], m, t[1]), (x, a)))
        out = sm(xs, mu0s, alb)
        tag = "f64" if x64 else "f32"
        np.save(os.path.join(out_dir, f"{tag}_{n}_toa.npy"), np.asarray(out.toa_up_reflectance))
        np.save(os.path.join(out_dir, f"{tag}_{n}_boa.npy"), np.asarray(out.boa_down_diffuse_I))
        print(f"{tag} nstr {n}: {min(med(sv), med(sm)):.3e} s per solve (best of vmap / "
              f"lax.map)", flush=True)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--nstr", default="8,16")
    ap.add_argument("--worker", choices=["32", "64"])
    ap.add_argument("--dir")
    a = ap.parse_args()
    nstrs = [int(x) for x in a.nstr.split(",")]
    if a.worker:
        _worker(a.worker == "64", nstrs, a.dir)
        return
    with tempfile.TemporaryDirectory() as d:
        for w in ("64", "32"):
            env = dict(os.environ, JAX_ENABLE_X64="1" if w == "64" else "0")
            subprocess.run([sys.executable, __file__, "--worker", w, "--dir", d, "--nstr",
                            a.nstr], check=True, env=env)
        for n in nstrs:
            for k in ("toa", "boa"):
                x = np.load(os.path.join(d, f"f32_{n}_{k}.npy")).astype(float)
                y = np.load(os.path.join(d, f"f64_{n}_{k}.npy"))
                e = float(np.max(np.abs(x - y) / np.maximum(np.abs(y), 1e-3)))
                print(f"nstr {n} {k}: float32 vs float64 max relative difference {e:.1e}")


if __name__ == "__main__":
    main()
