"""inference/*.toml validation (named errors) and `pmastro fit` outputs."""

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from astropy.io import fits
from nebula_util import write_spec

from pmastro.nebula._spec import load
from pmastro.spec import SpecError

ROOT = Path(__file__).parents[2]


def _fits(path, shape=(16, 16)):
    img = np.random.default_rng(0).normal(1.0, 0.1, shape).astype(np.float32)
    fits.PrimaryHDU(img).writeto(path)
    return path


FILE_DATA = '[data]\nfile = "img.fits"\nmask = "mask.fits"\n'


def _file_spec(tmp_path, mask_shape=(16, 16)):
    _fits(tmp_path / "img.fits")
    _fits(tmp_path / "mask.fits", mask_shape)
    spec = write_spec(tmp_path / "f.toml")
    text = spec.read_text()
    start = text.index("[data.synthetic]")
    end = text.index("[model]")
    spec.write_text(text[:start] + FILE_DATA + text[end:])
    return spec


def test_missing_fits_file(tmp_path):
    spec = _file_spec(tmp_path)
    (tmp_path / "img.fits").unlink()
    with pytest.raises(SpecError, match=r"f\.toml: data\.file: file not found: .*img\.fits"):
        load(spec)


def test_mask_shape_mismatch(tmp_path):
    spec = _file_spec(tmp_path, mask_shape=(8, 16))
    with pytest.raises(SpecError, match=r"data\.mask: mask shape \(8, 16\) does not match the "
                                        r"image shape \(16, 16\)"):
        load(spec)


def test_image_shape_mismatch_with_model(tmp_path):
    spec = _file_spec(tmp_path)
    spec.write_text(spec.read_text().replace("height = 16", "height = 12"))
    with pytest.raises(SpecError, match=r"data: image shape \(16, 16\).*\(12, 16\)"):
        load(spec)


def test_file_spec_loads(tmp_path):
    p = load(_file_spec(tmp_path))
    assert p.data.shape == (16, 16) and p.mask.all() and p.space.ndim == 6
    assert 0.05 < p.noise.sigma < 0.2  # 'auto': MAD of the border pixels (sd 0.1)


def test_inverted_bounds(tmp_path):
    spec = write_spec(tmp_path / "s.toml", **{"bounds = [0.1, 1.0]": "bounds = [1.0, 0.1]"})
    with pytest.raises(SpecError, match=r"s\.toml: params\.radius\.bounds: \[1\.0, 0\.1\] is "
                                        "inverted"):
        load(spec)


def test_unknown_parameter(tmp_path):
    spec = write_spec(tmp_path / "s.toml", **{"[params]\n": "[params]\nradiuss = 0.3\n"})
    with pytest.raises(SpecError, match=r"params\.radiuss: unknown parameter; allowed: "):
        load(spec)


def test_unknown_key_bad_solver_few_walkers(tmp_path):
    spec = write_spec(tmp_path / "a.toml", **{"[sampler]\n": "[sampler]\nwalker = 3\n"})
    with pytest.raises(SpecError, match=r"sampler\.walker: unknown key"):
        load(spec)
    spec = write_spec(tmp_path / "b.toml", **{"walkers = 12": "walkers = 10"})
    with pytest.raises(SpecError, match=r"sampler\.walkers: 10 is not allowed: must be >= 2 x"):
        load(spec)
    spec = write_spec(tmp_path / "c.toml", **{"[sampler]": '[fit]\nsolver = "adam"\n[sampler]'})
    with pytest.raises(SpecError, match=r"fit\.solver: 'adam'; allowed"):
        load(spec)
    spec = write_spec(tmp_path / "d.toml", **{"init = 0.5, bounds": "init = 1.5, bounds"})
    with pytest.raises(SpecError, match=r"params\.radius\.init: 1\.5 lies outside bounds"):
        load(spec)


@pytest.mark.slow
def test_shipped_synthetic_specs_load():
    for name in ("synthetic_shell.toml", "synthetic_voxel.toml", "synthetic_axisymmetric.toml"):
        load(ROOT / "inference" / name)


def test_ou5_spec_loads_with_wcs():
    # the spec names the data relative to itself: ../../shared/data beside the checkout
    if not (ROOT.parent / "shared/data/nebula/ou5_not_alfosc/ou5_ha.fits").exists():
        pytest.skip("shared data not present beside this checkout")
    p = load(ROOT / "inference" / "ou5_halpha.toml")
    assert p.header is not None and p.mask is not None
    assert p.data.shape == (p.model.view.height, p.model.view.width)


def test_fit_cli_writes_outputs(tmp_path):
    from pmastro.cli import main

    spec = write_spec(tmp_path / "s.toml", n=12)
    out = tmp_path / "out"
    assert main(["fit", str(spec), "-o", str(out)]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["successful"] and set(s["parameters"]) == {"x0", "y0", "radius", "width",
                                                         "log_peak", "sky"}
    for f in ("fit.fits", "residuals.fits", "fit.exr", "fit.png", "data.fits"):
        assert (out / f).stat().st_size > 0
    assert fits.getdata(out / "residuals.fits").shape == (12, 12)
    assert all(abs(v) < 4 for v in s["pull"].values())
    shutil.rmtree(out)


def test_cli_bad_spec_exit_code(tmp_path, capsys):
    from pmastro.cli import main

    spec = write_spec(tmp_path / "s.toml", **{"bounds = [0.1, 1.0]": "bounds = [1.0, 0.1]"})
    assert main(["fit", str(spec), "-o", str(tmp_path / "o")]) == 2
    assert "params.radius.bounds" in capsys.readouterr().err
