"""``method = "auto"`` with its settings' errors combined linearly or in quadrature
(``auto.COMBINE``), with or without ``auto.REUSE`` (a mode ``quadrature:noreuse``), on a
report scene, beside the report's fixed rows timed in the same process:
per tolerance the choice, predicted and measured error, auto seconds (pilot + render, as the
report), and the fastest fixed row meeting the tolerance.

    python benchmarks/scripts/auto_combine.py shell-single 1e-1,1e-2,1e-3 \
        [linear:noreuse,quadrature:noreuse,quadrature]
"""

import sys

import jax

jax.config.update("jax_enable_x64", True)

from pmastro import auto  # noqa: E402
from pmastro.bench import report  # noqa: E402
from pmastro.render import render  # noqa: E402


def main(name, tols, modes):
    ref = report.references()[name][0]
    scene, cam = report._scene_camera(name)
    fixed = []
    for fam, label, integ, spp in report._image_methods(name, False):
        if fam != "single scattering (deterministic)":
            continue
        fn = lambda integ=integ, spp=spp: render(scene, cam, integ, spp=spp,  # noqa: E731
                                                 key=jax.random.key(1))
        img, t = report._timed(fn)
        fixed.append((label, t, report.rel_l2(img, ref)))
        print(f"fixed {label}: {t:.4g} s, error {fixed[-1][2]:.3g}", flush=True)
    for mode in modes:
        auto.COMBINE, _, flag = mode.partition(":")
        auto.REUSE = flag != "noreuse"
        for tol in tols:
            ch = auto.choose(scene, cam, tol, orders=report.ORDERS[name],
                             max_seconds=report.MAX_AUTO_S)
            img, t = report._timed(lambda ch=ch: render(
                scene, cam, ch.integrator, spp=ch.spp, key=jax.random.key(2), focus="lights",
                focus_spp=ch.settings.get("focus_spp"), prepared=ch.prepared))
            ok = [f for f in fixed if f[2] <= tol]
            best = min(ok, key=lambda f: f[1]) if ok else None
            tot = ch.pilot_seconds + t
            print(f"{mode} tol {tol:g}: {ch.settings}; predicted {ch.predicted_error:.3g}, "
                  f"measured {report.rel_l2(img, ref):.3g}; pilot {ch.pilot_seconds:.3g} + "
                  f"render {t:.3g} = {tot:.3g} s; best fixed "
                  + (f"{best[0]} {best[1]:.3g} s -> auto / best {tot / best[1]:.2f}"
                     if best else "none"), flush=True)
    return 0


if __name__ == "__main__":
    modes = (sys.argv[3].split(",") if len(sys.argv) > 3 else
             ["linear:noreuse", "quadrature:noreuse", "quadrature"])
    sys.exit(main(sys.argv[1], [float(x) for x in sys.argv[2].split(",")], modes))
