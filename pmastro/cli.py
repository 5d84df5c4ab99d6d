"""The ``pmastro`` command."""

from __future__ import annotations

import argparse
import sys


def _demo(args) -> int:
    from .demo import main as demo_main

    return demo_main(args.rest)


def _bench(args) -> int:
    what = args.what
    if what == "transmittance":
        from .bench.transmittance import main as m
    elif what == "planeparallel":
        from .bench.planeparallel import main as m
    else:  # pragma: no cover - argparse restricts choices
        raise SystemExit(2)
    return m(args.rest)


def _planeparallel(args) -> int:
    from .planeparallel._cli import main as m

    return m(args.rest)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(
        prog="pmastro",
        description="Differentiable light transport in participating media.",
    )
    sub = p.add_subparsers(dest="cmd", required=True)
    d = sub.add_parser("demo", help="print a transmittance and phase-function table (default "
                       "scene)", add_help=False)
    d.add_argument("rest", nargs=argparse.REMAINDER)
    d.set_defaults(fn=_demo)
    b = sub.add_parser("bench", help="speed-against-error benchmarks", add_help=True)
    b.add_argument("what", choices=["transmittance", "planeparallel"])
    b.add_argument("rest", nargs=argparse.REMAINDER)
    b.set_defaults(fn=_bench)
    pp = sub.add_parser("planeparallel", help="solve plane-parallel cases (DISORT schema)",
                        add_help=False)
    pp.add_argument("rest", nargs=argparse.REMAINDER)
    pp.set_defaults(fn=_planeparallel)
    args = p.parse_args(argv)
    return int(args.fn(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
