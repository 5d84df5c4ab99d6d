"""The benchmark's pydisort timings: the file measured on this machine
(benchmarks/scripts/pydisort_timing.py) is read per layer count and stream count, each count
taking the faster of one column per call and the batch of columns in one call."""

import json
import re

import pytest

from pmastro.bench.planeparallel import _pydisort_timings


def test_local_pydisort_timings_take_the_faster_of_single_and_batched(tmp_path):
    summary = {"a_rayleigh_1layer_tau0.25 | ncol=1": {"8": 1.0e-4, "16": 3.0e-4},
               "a_rayleigh_1layer_tau0.25 | ncol=64": {"8": 2.0e-4, "16": 2.5e-4},
               "d_earthlike_40layers_550nm | ncol=1": {"8": 2.7e-3, "16": 1.1e-2},
               "d_earthlike_40layers_550nm | ncol=64": {"8": 2.5e-3, "16": 1.3e-2}}
    path = tmp_path / "t.json"
    path.write_text(json.dumps({"meta": {}, "summary_median_s": summary}))
    got = _pydisort_timings(str(path))
    assert got == {"1": {"8": 1.0e-4, "16": 2.5e-4}, "40": {"8": 2.5e-3, "16": 1.1e-2}}


def test_committed_local_timings_parse():
    from pmastro.bench.planeparallel import ROOT

    got = _pydisort_timings(str(ROOT / "benchmarks" / "refs" / "pydisort_timing_amd.json"))
    assert set(got) == {"1", "40"}
    assert all(t > 0 for by_n in got.values() for t in by_n.values())
    assert {"8", "16", "32"} <= set(got["40"])


def test_a_file_of_another_kind_is_refused_by_name(tmp_path):
    path = tmp_path / "timing.json"  # the shared file's layout: no per-ncol rows
    path.write_text(json.dumps({"summary_median_s": {
        "d_earthlike_40layers_550nm | fluxes_only | accur=0": {"8": 1.8e-4}}}))
    with pytest.raises(ValueError, match=re.escape("timing.json: no 'CASE | ncol=N' rows")):
        _pydisort_timings(str(path))
