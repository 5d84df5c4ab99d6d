"""The report's auto / best ratio divides by the best fixed row timed again beside auto."""

import numpy as np

from pmastro.bench import report


def _rows():
    # [scene, family, label, seconds, rel L2, rel L2 (noise removed), note]
    return [["slab", "plane-parallel (discrete ordinates)", "nstr 4", 1e-3, 0.037, 0.037, ""],
            ["slab", "plane-parallel (discrete ordinates)", "nstr 8", 2e-3, 0.0063, 0.0063, ""],
            ["slab", "path tracing", "1024 paths per direction", 4.0, 0.07, 0.07, ""],
            ["sky", "single scattering (deterministic)", "16 nodes, 1 spp", 5e-3, 0.015, 0.015,
             ""]]


def test_best_fixed_timer_times_the_fastest_row_meeting_the_tolerance():
    rows = _rows()
    assert report._best_fixed_timer("slab", 1e-3, rows, 0.0) is None  # none meets it
    assert report._best_fixed_timer("sky", 1e-2, rows, 0.0) is None   # its one row misses it
    t = report._best_fixed_timer("slab", 0.01, rows, 0.0)             # nstr 8, not nstr 4
    assert t is not None and t.row[2] == "nstr 8"
    s = t()
    assert np.isfinite(s) and s > 0
    # a reference too noisy to tell: no row counts as meeting the tolerance
    assert report._best_fixed_timer("slab", 0.1, rows, 0.2) is None
