"""Constants and fixtures shared by the dehaze tests, imported by name (like
tests/planeparallel/_pp_common). No conftest.py here: a second module named ``conftest`` would
shadow tests/conftest.py for the other test folders' ``from conftest import X64``."""

import pathlib

import jax
import pytest

from pmastro.dehaze import build_lut, load_sensor

DATA = pathlib.Path(__file__).parents[1] / "data" / "dehaze"
GEO = (44.0, 6.07, 133.8)  # the S2 Belgium scene: sun zenith, view zenith, relative azimuth


@pytest.fixture(scope="session", name="bands4")
def bands4_fixture():
    return load_sensor("sentinel2_msi").select(["B02", "B03", "B04", "B08"])


@pytest.fixture(scope="session", name="lut4")
def lut4_fixture(bands4):
    """One exact-geometry table for the S2 scene."""
    if not jax.config.jax_enable_x64:
        pytest.skip("the tables are built in float64")
    return build_lut(bands4, sun_zenith_deg=GEO[0], view_zenith_deg=GEO[1],
                     relative_azimuth_deg=GEO[2])
