"""``pmastro render [SPEC.toml] -o OUT[.exr|.npy] [--preview]``."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np


def write_outputs(img, job, out: Path, *, preview: bool, elapsed: float) -> list[Path]:
    from .io import atomic_path, atomic_save_npy, write_spectral_exr
    from .spectrum import linear_srgb, spectral_to_srgb

    wl = job.scene.wavelengths_nm
    written = []
    if out.suffix == ".npy":
        atomic_save_npy(out, img.astype(np.float32))
    else:
        rgb = linear_srgb(img, wl).astype(np.float32) if wl.size > 1 else None
        meta = {"pmastro_method": job.method, "pmastro_spp": int(job.spp),
                "pmastro_seed": int(job.seed), "pmastro_spec": str(job.source),
                "pmastro_length_unit": job.length_unit, "pmastro_render_seconds": elapsed}
        if getattr(job, "auto", None) is not None:
            meta.update({"pmastro_" + k.replace(".", "_"): v
                         for k, v in job.auto.metadata().items()})
        write_spectral_exr(out, img.astype(np.float32), wl, rgb=rgb, metadata=meta)
    written.append(out)
    if preview:
        from PIL import Image

        png = out.with_suffix(".png")
        srgb = (spectral_to_srgb(img, wl) * 255 + 0.5).astype(np.uint8)
        with atomic_path(png) as tmp:
            Image.fromarray(srgb).save(tmp, format="PNG")
        written.append(png)
    return written


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="pmastro render", description=__doc__)
    p.add_argument("spec", nargs="?", help="scene spec (TOML); default: the built-in scene")
    p.add_argument("-o", "--output", required=True, help="OUT.exr (default) or OUT.npy")
    p.add_argument("--preview", action="store_true", help="also write OUT.png (sRGB)")
    p.add_argument("--spp", type=int, help="override [render].spp")
    p.add_argument("--x64", action="store_true", help="render in float64")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--checkpoint", help="save the running sum after every progressive pass to "
                   "this .npz (atomic); with --resume, continue from it")
    p.add_argument("--resume", action="store_true",
                   help="continue an interrupted render from --checkpoint")
    p.add_argument("--devices", help="shard row batches over devices: 'all' or a count")
    a = p.parse_args(argv)
    if a.resume and not a.checkpoint:
        print("pmastro render: --resume needs --checkpoint FILE", file=sys.stderr)
        return 2
    if a.checkpoint and Path(a.checkpoint).exists() and not a.resume:
        print(f"pmastro render: checkpoint {a.checkpoint} exists; pass --resume to continue it "
              "or delete it to start over", file=sys.stderr)
        return 2
    devices = None
    if a.devices is not None:
        if a.devices == "all":
            devices = "all"
        elif a.devices.isdigit() and int(a.devices) >= 1:
            devices = int(a.devices)
        else:
            print(f"pmastro render: --devices={a.devices!r}: allowed 'all' or a count >= 1",
                  file=sys.stderr)
            return 2
    import jax

    if a.x64:
        jax.config.update("jax_enable_x64", True)
    from . import spec as S
    from .render import render

    try:
        job = S.load(a.spec) if a.spec else S.parse(S.DEFAULT_SPEC, path="<built-in default>")
    except S.SpecError as e:
        print(f"pmastro render: {e}", file=sys.stderr)
        return 2
    if a.spp is not None:
        if a.spp < 1:
            print(f"pmastro render: --spp={a.spp} must be >= 1", file=sys.stderr)
            return 2
        job.spp = a.spp
    out = Path(a.output)
    if out.suffix not in (".exr", ".npy"):
        out = out.with_name(out.name + ".exr")
    if not out.parent.exists():
        out.parent.mkdir(parents=True)
    import hashlib
    import signal

    src = Path(a.spec).read_bytes() if a.spec else S.DEFAULT_SPEC.encode()
    fp = hashlib.sha256(src).hexdigest() + f" x64={a.x64}"

    def _term(signum, frame):  # SIGTERM like Ctrl-C: stop; completed passes are checkpointed
        raise KeyboardInterrupt

    old = signal.signal(signal.SIGTERM, _term)
    t0 = time.perf_counter()
    focus = focus_spp = prepared = None
    job.auto = None
    try:
        if job.method == "auto":
            from .auto import ToleranceError, choose

            try:
                job.auto = choose(job.scene, job.camera, job.tolerance, orders=job.orders)
            except ToleranceError as e:
                print(f"pmastro render: method = \"auto\": {e}", file=sys.stderr)
                return 2
            job.integrator, job.spp = job.auto.integrator, job.auto.spp
            focus, focus_spp = "lights", job.auto.settings.get("focus_spp")
            prepared = job.auto.prepared  # e.g. the light cache built while piloting
            print(f"auto: {job.auto.method} {job.auto.settings} (predicted rel L2 "
                  f"{job.auto.predicted_error:.2g}, {job.auto.reason})", flush=True)
        img = render(job.scene, job.camera, job.integrator, spp=job.spp,
                     key=jax.random.key(job.seed), passes=job.passes,
                     progress=not a.no_progress, devices=devices, checkpoint=a.checkpoint,
                     fingerprint=fp, focus=focus, focus_spp=focus_spp, prepared=prepared)
    except KeyboardInterrupt:
        msg = (f"; completed passes are in {a.checkpoint}, continue with --resume"
               if a.checkpoint else "")
        print(f"pmastro render: interrupted, nothing written{msg}", file=sys.stderr)
        return 130
    except ValueError as e:
        print(f"pmastro render: {e}", file=sys.stderr)
        return 2
    finally:
        signal.signal(signal.SIGTERM, old)
    elapsed = time.perf_counter() - t0
    if not np.all(np.isfinite(img)):
        bad = int(np.sum(~np.isfinite(img)))
        print(f"pmastro render: {bad} non-finite pixel values; nothing written", file=sys.stderr)
        return 1
    files = write_outputs(img, job, out, preview=a.preview, elapsed=elapsed)
    print(f"rendered {job.camera.width}x{job.camera.height}x{img.shape[-1]} ({job.method}, "
          f"spp {job.spp}) in {elapsed:.1f} s -> " + ", ".join(str(f) for f in files))
    return 0


if __name__ == "__main__":
    sys.exit(main())
