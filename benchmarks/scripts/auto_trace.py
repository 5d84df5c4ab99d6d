"""Trace ``method = "auto"`` on a report scene: the greedy ascent rung by rung
(``auto.TRACE``), then the choice, its pilot seconds, and its error against the report's
reference (rendered as the report does).

    python benchmarks/scripts/auto_trace.py sky 1e-3 [1e-2 ...]
"""

import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

from pmastro import auto  # noqa: E402
from pmastro.bench import report  # noqa: E402
from pmastro.render import render  # noqa: E402


def main(name, tols):
    auto.TRACE = True
    ref = report.references()[name][0]
    scene, cam = report._scene_camera(name)
    for tol in tols:
        t0 = time.perf_counter()
        ch = auto.choose(scene, cam, tol, orders=report.ORDERS[name],
                         max_seconds=report.MAX_AUTO_S)
        wall = time.perf_counter() - t0
        img, t = report._timed(lambda ch=ch: render(
            scene, cam, ch.integrator, spp=ch.spp, key=jax.random.key(2), focus="lights",
            focus_spp=ch.settings.get("focus_spp"), prepared=ch.prepared))
        print(f"{name} tol {tol:g}: {ch.settings}; predicted error {ch.predicted_error:.3g}, "
              f"measured {report.rel_l2(img, ref):.3g}; pilot {ch.pilot_seconds:.3g} s, "
              f"render {t:.3g} s (predicted {ch.predicted_seconds:.3g}); choice wall "
              f"{wall:.3g} s", flush=True)


if __name__ == "__main__":
    main(sys.argv[1], [float(x) for x in sys.argv[2:]])
