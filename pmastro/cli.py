"""The ``pmastro`` command: ``pmastro SUBCOMMAND [ARGS]``."""

from __future__ import annotations

import os
import sys

# The jobs (render, planeparallel, dehaze, fit, sample) run with XLA:CPU's loop emitters: they
# compile the plane-parallel solver in ~0.55x the time, and every job measured ran faster with
# them, compilation included (0.73-0.92x the wall time; benchmarks/RESULTS_xla.md,
# ``benchmarks/scripts/xla_emitters.py jobs``), with outputs equal to rounding. ``bench`` keeps
# XLA's defaults, so its tables stay comparable with the recorded ones. An XLA_FLAGS that names
# the flag itself wins.
LOOP_EMITTERS = "--xla_cpu_use_fusion_emitters=false"
JOBS_WITH_LOOP_EMITTERS = ("render", "planeparallel", "dehaze", "fit", "sample")


def use_loop_emitters() -> bool:
    """Put ``LOOP_EMITTERS`` into XLA_FLAGS for this process, unless XLA_FLAGS already names
    the flag or JAX's CPU client exists (it reads XLA_FLAGS once, when it is created). Returns
    whether the loop emitters are in effect."""
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_cpu_use_fusion_emitters" in flags:
        return LOOP_EMITTERS in flags.split()
    try:
        from jax._src.xla_bridge import backends_are_initialized
    except ImportError:  # (a private helper of jax 0.9: without it, assume the client exists)
        return False
    if backends_are_initialized():  # too late: the client was made with the flags it had
        return False
    os.environ["XLA_FLAGS"] = f"{flags} {LOOP_EMITTERS}".strip()
    return True


USAGE = """usage: pmastro {render,bench,planeparallel,dehaze,fit,sample,demo} ...

  render [SPEC.toml] -o OUT[.exr|.npy] [--preview]   render a scene (built-in default without SPEC)
  bench {transmittance,render,planeparallel,dehaze,nebula,report,radiosity,photon,
         dehaze_tiles} [...]
                                                     speed-against-error benchmarks
  planeparallel CASES.json -o OUT.json               plane-parallel solver (DISORT case schema)
  dehaze INPUT -o OUTPUT [--sensor ...] [...]        surface reflectance from a hazy TOA image
  fit inference/X.toml -o OUTDIR                     fit a nebula model to images (optimistix)
  sample inference/X.toml -o OUTDIR [--resume]       posterior of a nebula model (emcee)
  demo                                               print a transmittance / phase table
"""


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(USAGE)
        return 0 if argv else 2
    cmd, rest = argv[0], argv[1:]
    if cmd in JOBS_WITH_LOOP_EMITTERS:
        use_loop_emitters()
    if cmd == "render":
        from .render_cli import main as m
    elif cmd == "demo":
        from .demo import main as m
    elif cmd == "planeparallel":
        from .planeparallel._cli import main as m
    elif cmd == "dehaze":
        from .dehaze.cli import main as m
    elif cmd == "fit":
        from .nebula.cli import fit_main as m
    elif cmd == "sample":
        from .nebula.cli import sample_main as m
    elif cmd == "bench":
        benches = ("transmittance", "render", "planeparallel", "dehaze", "nebula", "report",
                   "radiosity", "photon", "dehaze_tiles")
        if not rest or rest[0] not in benches:
            print(f"usage: pmastro bench {{{','.join(benches)}}} [...]", file=sys.stderr)
            return 2
        import importlib

        what, rest = rest[0], rest[1:]
        m = importlib.import_module(f"pmastro.bench.{what}").main
    else:
        print(f"pmastro: unknown command {cmd!r}\n{USAGE}", file=sys.stderr)
        return 2
    return int(m(rest) or 0)


if __name__ == "__main__":
    sys.exit(main())
