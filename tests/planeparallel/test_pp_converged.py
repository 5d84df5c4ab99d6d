"""Stream count chosen by convergence (``solve_converged``, ``pmastro planeparallel --nstr auto``).

Delta-M truncation leaves an error that falls slowly with nstr for strongly forward phase
functions: at a fixed 32 streams a Henyey-Greenstein g = 0.85 layer is off by several 1e-3 (the
Must-show bar of issue 4 is 1e-3), while the DISORT reference cases (g <= 0.75) are converged.
"""

import json
import re

import jax
import numpy as np
import pytest
from _pp_common import DATA, load_cases, rel_err

from pmastro.planeparallel import (
    Layers,
    layers_from_components,
    solve,
    solve_converged,
    solve_ladder,
)
from pmastro.planeparallel._cli import main

pytestmark = pytest.mark.skipif(not jax.config.jax_enable_x64,
                                reason="the solver is validated in float64")

GEOM = dict(view_mu=[0.1, 0.2, 0.4, 0.6, 0.8, 1.0], view_dphi_deg=[0.0, 90.0, 180.0])


def _hg(g, ssa, tau):
    return layers_from_components([{"dtau": tau, "ssa": ssa,
                                    "components": [{"kind": "hg", "g": g, "w": 1.0}]}])


def _err(a, b):
    """Largest difference of TOA reflectance and BOA diffuse radiance, in units of the Must-show
    rule (1 = 1e-3 relative, or 1e-6 absolute below 1e-3)."""
    return max(rel_err(a.toa_up_reflectance, b.toa_up_reflectance),
               rel_err(a.boa_down_diffuse_I, b.boa_down_diffuse_I))


@pytest.mark.slow  # 75 s; the CLI default stays covered by the reference cases through it
def test_strongly_forward_layer_converges_where_fixed_32_streams_fail():
    lay = _hg(0.85, 0.9, 1.0)
    kw = dict(mu0=1.0, albedo=0.0, **GEOM)
    sol, info = solve_converged(lay, **kw)
    ref = solve(lay, nstr=192, **kw)  # the same method, converged further
    assert info["converged"] and info["max_change"] <= info["rtol"] == 1e-4
    assert info["nstr_tried"] == [32, 64, 128]
    # the change from n to 2n bounds the error of the 2n solution here by far
    assert _err(sol, ref) < 0.1  # i.e. below 1e-4 relative
    assert _err(solve(lay, nstr=32, **kw), ref) > 2.0  # the old fixed default: > 2e-3


@pytest.mark.slow  # 20-95 s: keeps the default run under 15 min on 2 cores (README)
def test_reference_cases_through_cli_auto(tmp_path):
    """Two DISORT cases (HG g = 0.75 tau 8; Rayleigh) with the CLI's default stream choice:
    converged at 32 -> 64 and within the Must-show bar of DISORT at nstr 128 (far below it)."""
    cases = [c for c in load_cases() if c["id"] in ("c_hg_g0.75_ssa0.9_tau8_mu0_0.5",
                                                    "a_rayleigh_tau1_mu0_0.2_A0.8")]
    assert len(cases) == 2
    src = tmp_path / "cases.json"
    src.write_text(json.dumps(cases))
    out = tmp_path / "out.json"
    assert main([str(src), "-o", str(out)]) == 0
    got = json.loads(out.read_text())
    for g, c in zip(got, cases, strict=True):
        assert g["nstr_used"] == 64
        assert g["nstr_convergence"]["converged"]
        assert g["nstr_convergence"]["nstr_tried"] == [32, 64]
        for key in ("toa_up_reflectance", "boa_down_diffuse_I"):
            assert rel_err(g["outputs"][key], c["outputs"][key]) < 0.05, (c["id"], key)


def test_not_converged_at_the_cap_is_reported(tmp_path, capsys):
    case = json.loads(json.dumps(load_cases()[0]))
    case["id"] = "forward"
    case["inputs"]["layers"] = [{"dtau": 1.0, "ssa": 0.9,
                                 "components": [{"kind": "hg", "g": 0.98, "w": 1.0}]}]
    src = tmp_path / "cases.json"
    src.write_text(json.dumps([case]))
    out = tmp_path / "out.json"
    assert main([str(src), "-o", str(out), "--nstr-max", "64"]) == 0
    err = capsys.readouterr().err
    assert re.search(r"warning: case 0 \(id 'forward'\): not converged at nstr=64", err), err
    got = json.loads(out.read_text())[0]
    assert got["nstr_used"] == 64 and not got["nstr_convergence"]["converged"]
    assert got["nstr_convergence"]["max_change"] > 1e-4


@pytest.mark.parametrize("argv, match", [
    (["--nstr", "abc"], r"--nstr=abc is not allowed: must be an even integer >= 4 or 'auto'"),
    (["--nstr", "7"], r"--nstr=7 is not allowed"),
    (["--rtol", "0"], r"--rtol=0.0 is not allowed: must lie in \(0, 1\)"),
    (["--nstr-max", "5"], r"--nstr-max=5 is not allowed: must be an even integer >= 4"),
])
def test_cli_bad_stream_options_exit_2(tmp_path, capsys, argv, match):
    out = tmp_path / "o.json"
    assert main([str(DATA / "cases.json"), "-o", str(out)] + argv) == 2
    err = capsys.readouterr().err
    assert re.search(match, err) and "Traceback" not in err, err
    assert not out.exists()


def test_solve_converged_arguments_and_moment_cap():
    lay = _hg(0.5, 0.9, 1.0)
    kw = dict(mu0=0.5, **GEOM)
    with pytest.raises(ValueError, match=r"rtol=0 is not allowed"):
        solve_converged(lay, rtol=0, **kw)
    with pytest.raises(ValueError, match=r"nstr_max=9 is not allowed"):
        solve_converged(lay, nstr_max=9, **kw)
    with pytest.raises(TypeError, match="chooses nstr itself"):
        solve_converged(lay, nstr=16, **kw)
    # given Legendre moments chi_0..chi_16 allow at most 16 streams: one solve, not converged
    pm = np.asarray(0.5 ** np.arange(17))[None, :]
    sol, info = solve_converged(Layers(np.array([1.0]), np.array([0.9]), pmom=pm), **kw)
    assert info["nstr_tried"] == [16] and not info["converged"]
    assert np.all(np.isfinite(np.asarray(sol.toa_up_I)))


def test_solve_ladder_checks_its_inputs():
    # that it equals solve at each count: tests/test_auto.py (the choice solves its first
    # rungs with it)
    lay = _hg(0.5, 0.9, 1.0)
    kw = dict(mu0=0.5, albedo=0.3, **GEOM)
    with pytest.raises(ValueError, match="nstrs is empty"):
        solve_ladder(lay, nstrs=(), **kw)
    with pytest.raises(ValueError, match="too few phase moments"):
        solve_ladder(Layers(np.array([1.0]), np.array([0.9]), pmom=np.ones((1, 5))),
                     nstrs=(4, 6), **kw)
    with pytest.raises(ValueError, match=r"nstr=5 is not allowed"):
        solve_ladder(lay, nstrs=(4, 5), **kw)
    with pytest.raises(ValueError, match=r"mu0=1.5 is not allowed"):
        solve_ladder(lay, nstrs=(4,), **{**kw, "mu0": 1.5})
