"""The ``pmastro`` command: ``pmastro SUBCOMMAND [ARGS]``."""

from __future__ import annotations

import sys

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
