"""Re-time, on the machine at hand, the fixed report rows that the `auto` rows of
benchmarks/RESULTS_report.md are compared with (the rows cache holds rows measured earlier,
possibly on another machine). Same render calls and timing as `pmastro bench report`.

    python benchmarks/scripts/report_fixed_recheck.py
"""

import jax

jax.config.update("jax_enable_x64", True)

from pmastro.bench import report  # noqa: E402
from pmastro.bench._util import machine_description  # noqa: E402
from pmastro.integrators import SingleScattering  # noqa: E402
from pmastro.render import render  # noqa: E402
from pmastro.transmittance import GaussLegendre  # noqa: E402

ROWS = {
    "homog-single": [(32, 16, lambda s: SingleScattering(s, sampling="equiangular"))],
    "shell-single": [(s, spp, lambda s, lc=lc: SingleScattering(s, light_cache=lc))
                     for s, spp, lc in ((16, 1, 32), (32, 4, 48), (128, 16, 96))],
    "sky": [(s, spp, lambda s, g=g: SingleScattering(s, sampling="adaptive",
                                                     shadow=GaussLegendre(g)))
            for s, spp, g in ((16, 1, 8), (64, 4, 16))],
}


def main():
    refs = report.references()
    print("Machine:", machine_description())
    print("| scene | settings | wall s | rel L2 |")
    print("| --- | --- | --- | --- |")
    for name, mk in ROWS.items():
        scene, cam = report._scene_camera(name)
        for s, spp, f in mk:
            integ = f(s)

            def fn(scene=scene, cam=cam, integ=integ, spp=spp):
                return render(scene, cam, integ, spp=spp, key=jax.random.key(1))

            report._timed(fn, warm=False)
            img, t = report._timed(fn, warm=False)
            e = report.rel_l2(img, refs[name][0])
            print(f"| {name} | {s} nodes, {spp} spp | {t:.3g} | {e:.3g} |", flush=True)


if __name__ == "__main__":
    main()
