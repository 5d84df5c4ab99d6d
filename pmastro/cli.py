"""The ``pmastro`` command: ``pmastro SUBCOMMAND [ARGS]``."""

from __future__ import annotations

import sys

USAGE = """usage: pmastro {render,bench,planeparallel,demo} ...

  render [SPEC.toml] -o OUT[.exr|.npy] [--preview]   render a scene (built-in default without SPEC)
  bench {transmittance,render,planeparallel} [...]   speed-against-error benchmarks
  planeparallel CASES.json -o OUT.json               plane-parallel solver (DISORT case schema)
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
    elif cmd == "bench":
        if not rest or rest[0] not in ("transmittance", "render", "planeparallel"):
            print("usage: pmastro bench {transmittance,render,planeparallel} [...]",
                  file=sys.stderr)
            return 2
        what, rest = rest[0], rest[1:]
        if what == "transmittance":
            from .bench.transmittance import main as m
        elif what == "render":
            from .bench.render import main as m
        else:
            from .bench.planeparallel import main as m
    else:
        print(f"pmastro: unknown command {cmd!r}\n{USAGE}", file=sys.stderr)
        return 2
    return int(m(rest) or 0)


if __name__ == "__main__":
    sys.exit(main())
