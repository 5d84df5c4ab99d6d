"""Microseconds per call of the eager input checks and of a one-layer plane-parallel solve
(the report's slab case, nstr 4), and milliseconds of ``auto.choose_planeparallel`` with 2 or
3 rungs in its first compiled call.

    python benchmarks/scripts/check_overhead.py
"""

import time

import jax

jax.config.update("jax_enable_x64", True)

from pmastro import auto  # noqa: E402
from pmastro._checks import as_float_array, check_closed_range  # noqa: E402
from pmastro.bench import report  # noqa: E402
from pmastro.planeparallel import solve  # noqa: E402
from pmastro.planeparallel._api import _check_mu0, _check_view_mu, _checked_inputs  # noqa: E402
from pmastro.planeparallel._cli import parse_case  # noqa: E402


def us(f, n=200):
    f()
    t0 = time.perf_counter()
    for _ in range(n):
        f()
    return (time.perf_counter() - t0) / n * 1e6


def main():
    lay, kw = parse_case(report._slab_case(), 0)
    print(f"as_float_array(scalar): {us(lambda: as_float_array('a', 0.5, ndim=0)):.0f} us")
    print("as_float_array + check_closed_range: "
          f"{us(lambda: check_closed_range('a', as_float_array('a', 0.5, ndim=0), 0., 1.)):.0f} us")
    print(f"view_mu check: {us(lambda: _check_view_mu(kw['view_mu'])):.0f} us")
    print(f"mu0 check: {us(lambda: _check_mu0(kw['mu0'])):.0f} us")
    print("all checks of a solve: "
          f"{us(lambda: _checked_inputs(lay, (4,), None, None, 'superposition', **kw)):.0f} us")
    print(f"solve, nstr 4: {us(lambda: jax.block_until_ready(solve(lay, nstr=4, **kw))):.0f} us")
    for first in (2, 3, 2, 3):
        for tol in (0.1, 0.01, 0.001):
            ch = auto.choose_planeparallel(lay, tol, first=first, **kw)[1]
            t = report._timed(lambda tol=tol, first=first: auto.choose_planeparallel(
                lay, tol, first=first, **kw))[1]
            print(f"choose_planeparallel first={first} tol={tol:g}: nstr "
                  f"{ch.settings['nstr']}, {t * 1e3:.2f} ms")


if __name__ == "__main__":
    main()
