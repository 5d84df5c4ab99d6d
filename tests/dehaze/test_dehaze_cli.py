"""``pmastro dehaze`` end to end on a small real crop, and every bad-input case."""

import json
import shutil

import jax
import numpy as np
import pytest
import tifffile
from _dehaze_common import DATA

from pmastro.cli import main as pmastro_main
from pmastro.dehaze._io import read_geotiff, write_geotiff

pytestmark = pytest.mark.skipif(not jax.config.jax_enable_x64, reason="float64 tables")


@pytest.fixture()
def s2_crop(tmp_path):
    d = tmp_path / "in"
    shutil.copytree(DATA / "s2_mol_a_crop64", d)
    raw, tags, desc, _ = read_geotiff(d / "toa.tif")
    raw = raw.copy()
    raw[:, 7, 9] = 65535  # nodata in every band
    raw[0, 20, 21] = 65535  # nodata in one band
    write_geotiff(d / "toa.tif", raw, geotags=tags, description=desc, nodata=65535)
    return d / "toa.tif"


@pytest.mark.slow  # ~46 s; moved 2026-12-19 to keep the default run under 15 min on 2 cores
def test_end_to_end_small_crop(s2_crop, tmp_path, capsys):
    out = tmp_path / "out" / "sr.tif"
    out.parent.mkdir()
    prev = tmp_path / "out" / "prev.png"
    rc = pmastro_main(["dehaze", str(s2_crop), "-o", str(out), "--steps", "150",
                       "--band-integration", "1",
                       "--preview", str(prev)])
    assert rc == 0, capsys.readouterr().err
    sr = tifffile.imread(out)
    sig = tifffile.imread(tmp_path / "out" / "sr_sigma.tif")
    flags = tifffile.imread(tmp_path / "out" / "sr_flags.tif")
    atm = json.loads((tmp_path / "out" / "sr_atmosphere.json").read_text())
    assert sr.dtype == np.float32 and sr.shape == (7, 64, 64) and sig.shape == sr.shape
    # nodata preserved: NaN wherever any band was nodata, flagged
    assert np.isnan(sr[:, 7, 9]).all() and np.isnan(sr[:, 20, 21]).all()
    assert flags[7, 9] & 1 and flags[20, 21] & 1 and not flags[0, 0]
    ok = np.isfinite(sr[0])
    assert ok.sum() == 64 * 64 - 2
    toa = tifffile.imread(s2_crop).astype(float) / 1e4
    assert np.nanmedian(sr[0]) < np.median(toa[0][ok]) - 0.02  # the blue haze is removed
    assert np.all(sig[:, ok] > 0)
    for k in ("aod_550", "aod_550_sd", "angstrom_exponent", "angstrom_exponent_sd", "model"):
        assert k in atm
    assert 0 < atm["aod_550"] < 1.5 and atm["bands"][0] == "B02"
    assert "B09" not in atm["model"]["bands_in_estimation"]
    _, tags_in, _, _ = read_geotiff(s2_crop)
    _, tags_out, desc, _ = read_geotiff(out)
    assert {t[0]: t[3] for t in tags_in} == {t[0]: t[3] for t in tags_out}
    assert json.loads(desc)["bands"] == ["B02", "B03", "B04", "B08", "B8A", "B09", "B11"]
    assert prev.is_file()


BAD = [
    (["--bands", "B02,B03,B04"], "wrong band count: the file has 7 bands but 3"),
    (["--sensor", "modis"], "unknown sensor 'modis'"),
    (["--sun-zenith", "95"], r"sun_zenith=95.0 deg is outside the allowed range"),
    (["--sun-zenith", "90"], r"sun_zenith=90.0 deg is outside the allowed range"),
    (["--bands", "B02,B03,B04,B08,B8A,B09,B99"], "band 'B99' is not a band"),
]


@pytest.mark.parametrize("extra,msg", BAD)
def test_bad_input_exit_2_no_output(s2_crop, tmp_path, capsys, extra, msg):
    out = tmp_path / "o" / "sr.tif"
    out.parent.mkdir()
    rc = pmastro_main(["dehaze", str(s2_crop), "-o", str(out), *extra])
    err = capsys.readouterr().err
    assert rc == 2
    assert msg in err.replace("\n", " ") or __import__("re").search(msg, err)
    assert "Traceback" not in err
    assert list(out.parent.iterdir()) == []


def test_unreadable_and_missing_files(tmp_path, capsys):
    (tmp_path / "bad.tif").write_bytes(b"\x00" * 100)
    out = tmp_path / "o" / "sr.tif"
    out.parent.mkdir()
    for f, msg in (("bad.tif", "cannot read input"), ("none.tif", "no such file")):
        rc = pmastro_main(["dehaze", str(tmp_path / f), "-o", str(out), "--sensor",
                           "sentinel2_msi"])
        err = capsys.readouterr().err
        assert rc == 2 and msg in err and "Traceback" not in err
    assert list(out.parent.iterdir()) == []


def test_failure_while_writing_leaves_no_output(tmp_path):
    from pmastro.dehaze._io import write_outputs

    out = tmp_path / "o" / "sr.tif"
    out.parent.mkdir()
    a = np.zeros((2, 4, 4))
    # the preview (staged last) goes to a folder that does not exist
    with pytest.raises(OSError):
        write_outputs(out, a, a, np.zeros((4, 4), np.uint8), ["B02", "B03"], {"x": 1},
                      preview=(tmp_path / "nowhere" / "p.png", (a, a, [0, 1, 1])))
    assert list(out.parent.iterdir()) == []


def test_output_folder_missing_is_named_before_work(s2_crop, tmp_path, capsys):
    rc = pmastro_main(["dehaze", str(s2_crop), "-o", str(tmp_path / "no" / "sr.tif")])
    assert rc == 2 and "output folder" in capsys.readouterr().err


def test_usgs_crop_from_mtl(tmp_path, capsys):
    out = tmp_path / "sr.tif"
    rc = pmastro_main(["dehaze", str(DATA / "l8_usgs_portland_crop64" / "l1t_dn.tif"), "-o",
                       str(out), "--steps", "100", "--quiet", "--band-integration", "1"])
    assert rc == 0, capsys.readouterr().err
    atm = json.loads((tmp_path / "sr_atmosphere.json").read_text())
    assert atm["sensor"] == "landsat8_oli" and atm["bands"] == ["B2", "B3", "B4"]
    assert atm["geometry_deg"]["sun_zenith"] == pytest.approx(90 - 62.58246948)
