"""Shared helpers of the plane-parallel tests (reference data in tests/data/disort)."""

import json
import pathlib

import numpy as np

DATA = pathlib.Path(__file__).resolve().parents[1] / "data" / "disort"


def load_cases():
    with open(DATA / "cases.json", encoding="utf-8") as fh:
        return json.load(fh)


def load_checks():
    with open(DATA / "checks.json", encoding="utf-8") as fh:
        return json.load(fh)


def rel_err(got, ref, floor=1e-3, abs_tol=1e-6):
    """Largest error in units of the tolerance: relative 1e-3 where |ref| >= floor, else
    absolute 1e-6 (the Must-show rule) -- returns max(|d|/|ref|/1e-3 or |d|/1e-6)."""
    got = np.asarray(got, dtype=float)
    ref = np.asarray(ref, dtype=float)
    d = np.abs(got - ref)
    big = np.abs(ref) >= floor
    scaled = np.where(big, d / np.where(big, np.abs(ref), 1.0) / 1e-3, d / abs_tol)
    return float(np.max(scaled))


def assert_outputs_match(got, ref):
    """A CLI case's outputs against its DISORT reference: TOA reflectance and radiance, BOA
    diffuse radiance and the fluxes within the Must-show rule (``rel_err`` < 1), the single
    scattering within 1e-6 relative of the closed forms."""
    for key in ("toa_up_reflectance", "toa_up_I", "boa_down_diffuse_I"):
        assert rel_err(got[key], ref[key]) < 1.0, key
    for level in ("toa", "boa"):
        for key in ("direct_down", "diffuse_down", "up"):
            assert rel_err(got["fluxes"][level][key], ref["fluxes"][level][key]) < 1.0, (level, key)
    for key in ("toa_up_I_single_scatter", "boa_down_I_single_scatter"):
        np.testing.assert_allclose(got[key], ref[key], rtol=1e-6, atol=1e-12)


def assert_atm_correction_matches(got, ref, keys):
    """The atmospheric-correction terms ``keys`` that the reference has, within the rule."""
    for key in keys:
        if key in ref:
            assert rel_err(got[key], ref[key]) < 1.0, key
