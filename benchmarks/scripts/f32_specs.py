"""Every shipped render spec in float32 (the CLI's default) against float64 (``--x64``).

    python benchmarks/scripts/f32_specs.py [SPEC.toml ...]

Default: the built-in default scene and every spec in models/atmospheres and models/nebulae.
Each is rendered by ``pmastro render SPEC -o OUT.npy`` in both precisions (one subprocess each,
core 0), and the table gives the float32 image's difference from the float64 one: relative L2,
the largest |difference| over the image's largest value, and the largest relative difference
over the pixels above 1e-3 of the largest value, with where it is. Deterministic specs only
differ by rounding; a large figure is a precision problem (three were found this way:
benchmarks/RESULTS_precision.md).
"""

from __future__ import annotations

import pathlib
import subprocess
import sys
import tempfile

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[2]


def _render(spec, out, x64):
    cmd = ["taskset", "-c", "0", sys.executable, "-m", "pmastro", "render",
           *([str(spec)] if spec else []), "-o", str(out), *(["--x64"] if x64 else [])]
    subprocess.run(cmd, cwd=ROOT, check=True, capture_output=True)
    return np.load(out).astype(float)


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    specs = ([pathlib.Path(a) for a in argv] if argv else
             [None] + sorted((ROOT / "models").glob("atmospheres/*.toml"))
             + sorted((ROOT / "models").glob("nebulae/*.toml")))
    print("| spec | rel L2 | max abs diff / max | max rel diff (pixels > 1e-3 max) | at "
          "(row, col, channel) |\n| --- | --- | --- | --- | --- |")
    with tempfile.TemporaryDirectory() as d:
        for spec in specs:
            a = _render(spec, pathlib.Path(d) / "f32.npy", False)
            c = _render(spec, pathlib.Path(d) / "f64.npy", True)
            top = np.abs(c).max()
            diff = np.abs(a - c)
            big = np.abs(c) > 1e-3 * top
            rel = np.where(big, diff / np.where(big, np.abs(c), 1.0), 0.0)
            at = tuple(int(i) for i in np.unravel_index(np.argmax(rel), rel.shape))
            name = "(built-in default)" if spec is None else str(spec.relative_to(ROOT)
                                                                 if spec.is_absolute() else spec)
            print(f"| {name} | {np.linalg.norm(a - c) / np.linalg.norm(c):.2e} | "
                  f"{diff.max() / top:.2e} | {rel.max():.2e} | {at} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
