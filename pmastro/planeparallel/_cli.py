"""``pmastro planeparallel CASES.json -o OUT.json [--nstr N|auto] [--rtol R] [--nstr-max N]``.

CASES.json is a JSON list of cases in the schema of the DISORT references
(tests/data/disort/cases.json): each case has ``inputs`` with ``layers`` (top first; ``dtau``,
``ssa``, ``components`` with ``kind`` rayleigh / hg / isotropic, weight ``w`` and ``g`` for hg),
``surface.albedo``, ``mu0``, ``view_mu``, ``view_dphi_deg`` and optionally ``fbeam``, ``fisot``,
``fluor``, ``phi0_deg``. OUT.json is the same list with ``outputs`` filled (arrays ``[dphi][mu]``;
see README of the references for the meanings), written atomically.

Streams: by default (``--nstr auto``) each case is solved at 32, 64, ... streams until the outputs
change by at most ``--rtol`` (1e-4) from the previous count, up to ``--nstr-max`` (128):
strongly forward-scattering aerosols need far more streams than Rayleigh or g <= 0.75 layers
(see :func:`pmastro.planeparallel.solve_converged`). Each output case records ``nstr_used``
and ``nstr_convergence``; a case that is not converged at ``--nstr-max`` is named on stderr.
``--nstr N`` solves every case at N streams.

Malformed input: a message naming the case (index and id) and the key, exit code 2.
"""

from __future__ import annotations

import argparse
import json
import math
import sys

import jax
import numpy as np

from ..io import atomic_write
from ._api import Layers, solve, solve_converged

_KINDS = ("rayleigh", "hg", "isotropic")


class CaseError(ValueError):
    pass


def _num(where: str, d: dict, key: str, default=None):
    if key not in d:
        if default is not None:
            return default
        raise CaseError(f"{where}: missing key {key!r}")
    v = d[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise CaseError(f"{where}: key {key!r} must be a finite number, got {v!r}")
    return float(v)


def _num_list(where: str, d: dict, key: str):
    if key not in d:
        raise CaseError(f"{where}: missing key {key!r}")
    v = d[key]
    if not isinstance(v, list) or not v or not all(
            isinstance(x, (int, float)) and not isinstance(x, bool) for x in v):
        raise CaseError(f"{where}: key {key!r} must be a non-empty list of numbers, got {v!r}")
    return [float(x) for x in v]


def parse_case(case, index: int):
    """Validate one case dict; return (layers, kwargs for solve)."""
    cid = case.get("id", "?") if isinstance(case, dict) else "?"
    where = f"case {index} (id {cid!r})"
    if not isinstance(case, dict):
        raise CaseError(f"{where}: must be an object with key 'inputs'")
    inp = case.get("inputs")
    if not isinstance(inp, dict):
        raise CaseError(f"{where}: missing key 'inputs' (an object)")
    layers = inp.get("layers")
    if not isinstance(layers, list) or not layers:
        raise CaseError(f"{where}: key 'inputs.layers' must be a non-empty list of layers")
    from ..phase import HenyeyGreenstein, Isotropic, Rayleigh, mix

    taus, ssas, phases = [], [], []
    for i, lay in enumerate(layers):
        lw = f"{where}: inputs.layers[{i}]"
        if not isinstance(lay, dict):
            raise CaseError(f"{lw}: must be an object")
        taus.append(_num(lw, lay, "dtau"))
        ssas.append(_num(lw, lay, "ssa"))
        comps = lay.get("components")
        if not isinstance(comps, list) or not comps:
            raise CaseError(f"{lw}: key 'components' must be a non-empty list")
        ph, ws = [], []
        for j, comp in enumerate(comps):
            cw = f"{lw}.components[{j}]"
            if not isinstance(comp, dict):
                raise CaseError(f"{cw}: must be an object")
            kind = comp.get("kind")
            if kind not in _KINDS:
                raise CaseError(f"{cw}: key 'kind' is {kind!r}; allowed: {', '.join(_KINDS)}")
            w = _num(cw, comp, "w")
            if w < 0:
                raise CaseError(f"{cw}: key 'w' = {w} must be >= 0")
            try:
                if kind == "rayleigh":
                    ph.append(Rayleigh(_num(cw, comp, "depolarization", 0.0)))
                elif kind == "hg":
                    ph.append(HenyeyGreenstein(_num(cw, comp, "g")))
                else:
                    ph.append(Isotropic())
            except ValueError as e:
                raise CaseError(f"{cw}: {e}") from None
            ws.append(w)
        if sum(ws) <= 0:
            raise CaseError(f"{lw}: component weights 'w' sum to 0")
        phases.append(mix(ph, np.asarray(ws)))
    surf = inp.get("surface", {"albedo": 0.0})
    if not isinstance(surf, dict):
        raise CaseError(f"{where}: key 'inputs.surface' must be an object")
    if surf.get("type", "lambertian") != "lambertian":
        raise CaseError(f"{where}: key 'inputs.surface.type' is {surf.get('type')!r}; allowed: "
                        f"'lambertian'")
    kw = dict(
        albedo=_num(f"{where}: inputs.surface", surf, "albedo", 0.0),
        mu0=_num(f"{where}: inputs", inp, "mu0"),
        view_mu=_num_list(f"{where}: inputs", inp, "view_mu"),
        view_dphi_deg=_num_list(f"{where}: inputs", inp, "view_dphi_deg"),
        fbeam=_num(f"{where}: inputs", inp, "fbeam", 1.0),
        fisot=_num(f"{where}: inputs", inp, "fisot", 0.0),
        fluor=_num(f"{where}: inputs", inp, "fluor", 0.0),
    )
    if inp.get("thermal_emission", False):
        raise CaseError(f"{where}: key 'inputs.thermal_emission' = true is not supported")
    phi0 = _num(f"{where}: inputs", inp, "phi0_deg", 0.0)
    kw["view_dphi_deg"] = [p - phi0 for p in kw["view_dphi_deg"]]
    try:
        lay = Layers(np.asarray(taus), np.asarray(ssas), phase=tuple(phases))
    except ValueError as e:
        raise CaseError(f"{where}: inputs.layers: {e}") from None
    return lay, kw


def _lst(x):
    return np.asarray(x, dtype=float).tolist()


def outputs(sol, mu0: float, fbeam: float) -> dict:
    e_in = mu0 * fbeam if fbeam > 0 else mu0
    f = lambda x: float(np.asarray(x))
    out = {
        "toa_up_I": _lst(sol.toa_up_I),
        "toa_up_reflectance": _lst(sol.toa_up_reflectance),
        "boa_down_diffuse_I": _lst(sol.boa_down_diffuse_I),
        "fluxes": {
            "toa": {"direct_down": f(sol.toa_direct_down), "diffuse_down": f(sol.toa_diffuse_down),
                    "up": f(sol.toa_up)},
            "boa": {"direct_down": f(sol.boa_direct_down), "diffuse_down": f(sol.boa_diffuse_down),
                    "up": f(sol.boa_up)},
        },
        "flux_ratios": {
            "R_toa": f(sol.toa_up) / e_in,
            "T_direct": f(sol.boa_direct_down) / e_in,
            "T_diffuse": f(sol.boa_diffuse_down) / e_in,
            "T_total": (f(sol.boa_direct_down) + f(sol.boa_diffuse_down)) / e_in,
        },
        "toa_up_I_single_scatter": _lst(sol.toa_up_I_single_scatter),
        "toa_up_reflectance_single_scatter": _lst(np.pi * np.asarray(sol.toa_up_I_single_scatter)
                                                  / e_in),
        "boa_down_I_single_scatter": _lst(sol.boa_down_I_single_scatter),
    }
    if sol.S_bottom is not None:
        t_tot = f(sol.T_mu0_total)
        t_dir = f(sol.T_mu0_direct)
        out["atm_correction"] = {
            "path_reflectance": _lst(sol.path_reflectance),
            "T_mu0_total": t_tot,
            "T_mu0_direct": t_dir,
            "T_mu0_diffuse": t_tot - t_dir,
            "T_up_view_from_fluor": _lst(sol.T_up),
            "S_bottom_fluor": f(sol.S_bottom),
            "S_top_fisot": f(sol.S_top),
        }
    return out


def run_cases(cases, nstr="auto", *, rtol: float = 1e-4, nstr_max: int = 128,
              warn=None) -> list:
    """Solve every case; ``nstr`` an even int, or ``"auto"`` (doubling from 32 until the outputs
    change by at most ``rtol``, up to ``nstr_max``). ``warn(msg)`` is told about cases that are
    not converged at ``nstr_max``."""
    if not isinstance(cases, list):
        raise CaseError("CASES.json must hold a JSON list of cases")
    parsed = [parse_case(c, i) for i, c in enumerate(cases)]  # validate everything first
    results = []
    for i, (case, (lay, kw)) in enumerate(zip(cases, parsed, strict=True)):
        where = f"case {i} (id {case.get('id', '?')!r})"
        try:
            if nstr == "auto":
                sol, info = solve_converged(lay, rtol=rtol, nstr_max=nstr_max, **kw)
                used = info["nstr_tried"][-1]
                if not info["converged"] and warn is not None:
                    tried = info["nstr_tried"]
                    why = (f"largest change from nstr={tried[-2]}: {info['max_change']:.1e} > "
                           f"rtol={rtol:g}" if len(tried) > 1 else
                           "no second stream count to compare with")
                    warn(f"{where}: not converged at nstr={used} ({why}); raise --nstr-max "
                         f"for a converged result")
            else:
                sol, info, used = solve(lay, nstr=nstr, **kw), None, nstr
        except ValueError as e:
            raise CaseError(f"{where}: {e}") from None
        new = dict(case)
        new["outputs"] = outputs(sol, kw["mu0"], kw["fbeam"])
        new["nstr_used"] = used
        if info is not None:
            new["nstr_convergence"] = info
        new["solver"] = "pmastro.planeparallel (discrete ordinates, delta-M + NT TMS/IMS)"
        results.append(new)
    return results


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="pmastro planeparallel",
                                 description="Plane-parallel multiple scattering for a list of "
                                             "cases (DISORT reference schema).")
    ap.add_argument("cases", help="CASES.json: a JSON list of cases with 'inputs'")
    ap.add_argument("-o", "--output", required=True, help="OUT.json (written atomically)")
    ap.add_argument("--nstr", default="auto",
                    help="streams: an even integer >= 4, or 'auto' (default): doubled from 32 "
                         "per case until the outputs change by at most --rtol")
    ap.add_argument("--rtol", type=float, default=1e-4,
                    help="--nstr auto: largest relative change allowed between successive "
                         "stream counts (default 1e-4; absolute, in units of the source, for "
                         "values below 1e-3 of it)")
    ap.add_argument("--nstr-max", type=int, default=128,
                    help="--nstr auto: most streams tried (default 128)")
    args = ap.parse_args(argv)
    jax.config.update("jax_enable_x64", True)
    try:
        with open(args.cases, encoding="utf-8") as fh:
            cases = json.load(fh)
    except OSError as e:
        print(f"pmastro planeparallel: cannot read {args.cases}: {e.strerror}", file=sys.stderr)
        return 2
    except json.JSONDecodeError as e:
        print(f"pmastro planeparallel: {args.cases} is not valid JSON: {e}", file=sys.stderr)
        return 2
    nstr = args.nstr
    if nstr != "auto":
        try:
            nstr = int(nstr)
        except ValueError:
            nstr = None
        if nstr is None or nstr < 4 or nstr % 2:
            print(f"pmastro planeparallel: --nstr={args.nstr} is not allowed: must be an even "
                  f"integer >= 4 or 'auto'", file=sys.stderr)
            return 2
    if not (math.isfinite(args.rtol) and 0.0 < args.rtol < 1.0):
        print(f"pmastro planeparallel: --rtol={args.rtol} is not allowed: must lie in (0, 1)",
              file=sys.stderr)
        return 2
    if args.nstr_max < 4 or args.nstr_max % 2:
        print(f"pmastro planeparallel: --nstr-max={args.nstr_max} is not allowed: must be an "
              f"even integer >= 4", file=sys.stderr)
        return 2
    try:
        results = run_cases(cases, nstr, rtol=args.rtol, nstr_max=args.nstr_max,
                            warn=lambda m: print(f"pmastro planeparallel: warning: {m}",
                                                 file=sys.stderr))
    except (CaseError, ValueError, TypeError) as e:
        print(f"pmastro planeparallel: {e}", file=sys.stderr)
        return 2
    with atomic_write(args.output, "w") as fh:
        json.dump(results, fh, indent=1)
        fh.write("\n")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
