"""examples/dehaze.ipynb runs top to bottom at a small size (slow: a fresh kernel compiles)."""

import os
import pathlib

import pytest

ROOT = pathlib.Path(__file__).parents[2]


@pytest.mark.slow
def test_dehaze_notebook_executes():
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    nb = nbformat.read(ROOT / "examples" / "dehaze.ipynb", as_version=4)
    env = {"PMASTRO_DEHAZE_SCENE": str(ROOT / "tests" / "data" / "dehaze" / "s2_mol_a_crop64"
                                       / "toa.tif"),
           "PMASTRO_DEHAZE_CROP": "64", "PMASTRO_DEHAZE_STEPS": "100"}
    old = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    try:
        nbclient.NotebookClient(nb, timeout=600, kernel_name="python3",
                                resources={"metadata": {"path": str(ROOT / "examples")}}
                                ).execute()
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    text = "".join(o.get("text", "") for c in nb.cells if c.cell_type == "code"
                   for o in c.get("outputs", []))
    assert "aod_550" in text and "Traceback" not in text
