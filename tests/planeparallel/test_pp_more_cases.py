"""DISORT cases beyond the shared ones, not the withheld ones (Henyey-Greenstein g = 0.9; the
Earth-like column at 400 and 865 nm), made here with pydisort through the shared generator's
functions (benchmarks/scripts/disort_more_cases.py), through the CLI with its default stream
choice: the same rule as tests/planeparallel/test_pp_disort.py (1e-3 relative, 1e-6 absolute
below 1e-3), against DISORT at nstr 128."""

import json

import jax
import pytest
from _pp_common import DATA, assert_atm_correction_matches, assert_outputs_match

from pmastro.planeparallel._cli import main

pytestmark = [pytest.mark.skipif(not jax.config.jax_enable_x64,
                                 reason="the solver is validated in float64"),
              pytest.mark.slow]

with open(DATA / "more_cases.json", encoding="utf-8") as fh:
    CASES = json.load(fh)


@pytest.fixture(scope="module")
def cli_out(tmp_path_factory):
    out = tmp_path_factory.mktemp("pp") / "out.json"
    assert main([str(DATA / "more_cases.json"), "-o", str(out)]) == 0
    with open(out, encoding="utf-8") as fh:
        return json.load(fh)


def test_the_file_has_the_new_kinds():
    ids = [c["id"] for c in CASES]
    assert sum(i.startswith("c_hg_g0.9_") for i in ids) == 8
    assert {"d_earthlike_400nm", "d_earthlike_865nm"} <= set(ids)
    # the withheld cases (tests/data/disort/PROVENANCE.md) are not among them
    assert not any(i.startswith("c_hg_g0.85_") for i in ids)
    assert not {"d_earthlike_550nm", "d_earthlike_650nm"} & set(ids)


@pytest.mark.parametrize("i", range(len(CASES)), ids=[c["id"] for c in CASES])
def test_case_matches_disort(cli_out, i):
    ref = CASES[i]["outputs"]
    got = cli_out[i]["outputs"]
    assert_outputs_match(got, ref)
    assert_atm_correction_matches(got["atm_correction"], ref["atm_correction"],
                                  ("S_bottom_fluor", "T_mu0_total", "T_mu0_direct",
                                   "T_mu0_diffuse", "T_up_view_from_fluor", "path_reflectance"))
