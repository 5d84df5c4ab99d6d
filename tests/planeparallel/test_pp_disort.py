"""Every DISORT reference case reproduced through the CLI (`pmastro planeparallel`)."""

import json
import subprocess
import sys

import jax
import numpy as np
import pytest
from _pp_common import (
    DATA,
    assert_atm_correction_matches,
    assert_outputs_match,
    load_cases,
    rel_err,
)

from pmastro.planeparallel import layers_from_components, solve
from pmastro.planeparallel._cli import main

pytestmark = pytest.mark.skipif(not jax.config.jax_enable_x64,
                                reason="the solver is validated in float64")

CASES = load_cases()
NSTR = 32


@pytest.fixture(scope="module")
def cli_out(tmp_path_factory):
    out = tmp_path_factory.mktemp("pp") / "out.json"
    assert main([str(DATA / "cases.json"), "-o", str(out), "--nstr", str(NSTR)]) == 0
    with open(out, encoding="utf-8") as fh:
        return json.load(fh)


def test_cli_covers_every_case(cli_out):
    assert len(cli_out) == len(CASES) == 69
    assert [c["id"] for c in cli_out] == [c["id"] for c in CASES]


@pytest.mark.parametrize("i", range(len(CASES)), ids=[c["id"] for c in CASES])
def test_case_matches_disort(cli_out, i):
    assert_outputs_match(cli_out[i]["outputs"], CASES[i]["outputs"])


@pytest.mark.parametrize("i", range(len(CASES)), ids=[c["id"] for c in CASES])
def test_atm_correction_matches_disort(cli_out, i):
    ref = CASES[i]["outputs"]["atm_correction"]
    got = cli_out[i]["outputs"]["atm_correction"]
    assert_atm_correction_matches(got, ref, ("S_bottom_fluor", "S_top_fisot", "T_mu0_total",
                                             "T_mu0_direct", "T_mu0_diffuse",
                                             "T_up_view_from_fluor", "path_reflectance"))
    if "T_down_view_from_beam" in ref:  # reciprocity: T_up(mu) = beam transmittance at mu
        assert rel_err(got["T_up_view_from_fluor"], ref["T_down_view_from_beam"]) < 1.0


def test_tight_agreement_at_equal_nstr(cli_out):
    """Same method as DISORT: at equal nstr the results agree far below the Must-show bar."""
    worst = 0.0
    for i, c in enumerate(CASES):
        ref = c["outputs"]["outputs_by_nstr"][str(NSTR)]
        got = cli_out[i]["outputs"]
        for key in ("toa_up_I", "boa_down_diffuse_I"):
            r = np.asarray(ref[key])
            worst = max(worst, float(np.max(np.abs(np.asarray(got[key]) - r) / np.abs(r))))
    assert worst < 1e-6


def test_equal_nstr_16_with_delta_m_and_nt_corrections():
    """HG cases at nstr = 16, where delta-M, TMS and IMS all matter, vs DISORT at nstr = 16."""
    for c in CASES:
        if not c["id"].startswith("c_"):
            continue
        inp = c["inputs"]
        sol = solve(layers_from_components(inp["layers"]), mu0=inp["mu0"],
                    view_mu=inp["view_mu"], view_dphi_deg=inp["view_dphi_deg"],
                    albedo=inp["surface"]["albedo"], nstr=16)
        ref = c["outputs"]["outputs_by_nstr"]["16"]
        np.testing.assert_allclose(sol.toa_up_I, ref["toa_up_I"], rtol=1e-6)
        np.testing.assert_allclose(sol.boa_down_diffuse_I, ref["boa_down_diffuse_I"], rtol=1e-6)


def test_cli_as_module(tmp_path):
    cases = [CASES[12], CASES[36]]
    src = tmp_path / "cases.json"
    src.write_text(json.dumps(cases))
    out = tmp_path / "out.json"
    r = subprocess.run([sys.executable, "-m", "pmastro.planeparallel._cli", str(src), "-o",
                        str(out), "--nstr", "16"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    got = json.loads(out.read_text())
    assert rel_err(got[0]["outputs"]["toa_up_reflectance"],
                   cases[0]["outputs"]["toa_up_reflectance"]) < 1.0


@pytest.mark.parametrize("mutate, match", [
    (lambda c: c[0]["inputs"].pop("mu0"), r"case 0 \(id 'x'\).*missing key 'mu0'"),
    (lambda c: c[0]["inputs"]["layers"][0].update(dtau="a"), r"case 0.*'dtau' must be a finite"),
    (lambda c: c[0]["inputs"]["layers"][0]["components"][0].update(kind="mie"),
     r"case 0.*components\[0\].*'kind' is 'mie'"),
    (lambda c: c[0]["inputs"].update(view_mu=[0.5, 0.2]), r"case 0.*view_mu.*sorted"),
    (lambda c: c[0]["inputs"].update(mu0=1.5), r"case 0.*mu0=1.5.*\(0, 1\]"),
    (lambda c: c[0]["inputs"]["layers"][0].update(ssa=1.2), r"case 0.*Layers.ssa"),
    (lambda c: c[0].pop("inputs"), r"case 0.*missing key 'inputs'"),
])
def test_cli_malformed_input_exit_2(tmp_path, capsys, mutate, match):
    cases = [json.loads(json.dumps(CASES[12]))]
    cases[0]["id"] = "x"
    mutate(cases)
    src = tmp_path / "cases.json"
    src.write_text(json.dumps(cases))
    out = tmp_path / "out.json"
    assert main([str(src), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    import re

    assert re.search(match, err), err
    assert not out.exists()


def test_cli_unreadable_and_bad_json(tmp_path, capsys):
    assert main([str(tmp_path / "missing.json"), "-o", str(tmp_path / "o.json")]) == 2
    bad = tmp_path / "bad.json"
    bad.write_text("[{")
    assert main([str(bad), "-o", str(tmp_path / "o.json")]) == 2
    assert "not valid JSON" in capsys.readouterr().err
