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
