"""Readers and writers: GeoTIFF tags, MTL parsing, scenes, atomic multi-file outputs."""

import json

import numpy as np
import pytest
import tifffile
from _dehaze_common import DATA

from pmastro.dehaze._io import GEO_TAGS, read_geotiff, read_mtl, read_scene, write_geotiff


def test_geotiff_tags_and_band_order_round_trip(tmp_path):
    raw, tags, desc, nodata = read_geotiff(DATA / "s2_mol_a_crop64" / "toa.tif")
    assert raw.shape == (7, 64, 64) and nodata == 65535
    assert desc.startswith("bands=B02,B03,B04,B08,B8A,B09,B11")
    out = tmp_path / "x.tif"
    write_geotiff(out, raw.astype(np.float32) / 1e4, geotags=tags, description=desc,
                  nodata="nan")
    raw2, tags2, desc2, nod2 = read_geotiff(out)
    assert desc2 == desc and np.isnan(nod2)
    np.testing.assert_array_equal(raw2, (raw.astype(np.float32) / 1e4))
    t1 = {t[0]: t[3] for t in tags}
    t2 = {t[0]: t[3] for t in tags2}
    assert set(t1) == set(t2) and set(t1) <= set(GEO_TAGS)
    for code in t1:
        assert t1[code] == t2[code]
    assert t1[33922][3:5] == (657360.0, 5685280.0)  # tiepoint of the crop (PROVENANCE.md)


def test_mtl_txt_and_json_match_provenance():
    a = read_mtl(DATA / "LC80200392015216LGN00_MTL.txt")
    assert a["sun_elevation"] == pytest.approx(64.74360932)
    assert a["sun_azimuth"] == pytest.approx(115.87210674)
    assert a["earth_sun_distance"] == pytest.approx(1.0145544)
    assert a["reflectance_mult"][4] == pytest.approx(2e-5)
    assert a["reflectance_add"][4] == pytest.approx(-0.1)
    assert sorted(a["reflectance_mult"]) == list(range(1, 10))
    b = read_mtl(DATA / "l8_usgs_portland_crop64" / "LC80460282016177LGN00_MTL.json")
    assert b["sun_elevation"] == pytest.approx(62.58246948)
    assert b["sun_azimuth"] == pytest.approx(139.32619154)
    assert b["earth_sun_distance"] == pytest.approx(1.0165183)
    assert b["reflectance_mult"][2] == pytest.approx(2e-5)
    assert b["reflectance_add"][3] == pytest.approx(-0.1)


def test_usgs_scene_reflectance_from_mtl():
    sc = read_scene(DATA / "l8_usgs_portland_crop64" / "l1t_dn.tif")
    raw = tifffile.imread(DATA / "l8_usgs_portland_crop64" / "l1t_dn.tif")
    assert sc.sensor == "landsat8_oli" and sc.band_names == ["B2", "B3", "B4"]
    assert sc.geometry["sun_zenith"] == pytest.approx(90 - 62.58246948)
    want = (2e-5 * raw[0, 5, 7] - 0.1) / np.sin(np.deg2rad(62.58246948))
    assert sc.toa[0, 5, 7] == pytest.approx(want)


def test_openeo_scene_geometry_and_nodata(tmp_path):
    sc = read_scene(DATA / "s2_mol_a_crop64" / "toa.tif")
    assert sc.sensor == "sentinel2_msi" and sc.band_names[0] == "B02"
    assert sc.geometry == pytest.approx({"sun_zenith": 44.0, "view_zenith": 6.0703,
                                         "relative_azimuth": 133.8125})
    raw, tags, desc, _ = read_geotiff(DATA / "s2_mol_a_crop64" / "toa.tif")
    raw = raw.copy()
    raw[:, 3, 4] = 65535
    raw[2, 10, 10] = 65534
    d = tmp_path / "s"
    d.mkdir()
    write_geotiff(d / "toa.tif", raw, geotags=tags, description=desc, nodata=65535)
    (d / "meta.json").write_text((DATA / "s2_mol_a_crop64" / "meta.json").read_text())
    sc = read_scene(d / "toa.tif")
    assert np.isnan(sc.toa[:, 3, 4]).all() and sc.saturated[10, 10]
    assert np.isfinite(sc.toa[:, 3, 5]).all()


def test_angles_json_and_png(tmp_path):
    from PIL import Image

    img = np.zeros((20, 30, 3), np.uint8) + np.array([200, 120, 60], np.uint8)
    img[0, 0] = 255
    Image.fromarray(img).save(tmp_path / "a.png")
    (tmp_path / "angles.json").write_text(json.dumps({"sun_zenith": 30, "sun_azimuth": 150,
                                                      "view_azimuth": 100}))
    sc = read_scene(tmp_path / "a.png")
    assert sc.sensor == "rgb_camera" and sc.band_names == ["R", "G", "B"]
    assert sc.toa.shape == (3, 20, 30) and sc.toa[0, 1, 1] == pytest.approx(200 / 255)
    assert sc.saturated[0, 0] and not sc.saturated[1, 1]
    assert sc.geometry == {"sun_zenith": 30.0, "relative_azimuth": 50.0}


def test_unreadable_files_are_named(tmp_path):
    (tmp_path / "junk.tif").write_bytes(b"not a tiff at all")
    with pytest.raises(ValueError, match="cannot read input .*junk.tif"):
        read_scene(tmp_path / "junk.tif")
    with pytest.raises(ValueError, match="no such file"):
        read_scene(tmp_path / "missing.tif")
    (tmp_path / "x.bmp").write_bytes(b"BM")
    with pytest.raises(ValueError, match="unknown format"):
        read_scene(tmp_path / "x.bmp")


def test_exr_output_keeps_nodata_as_a_channel(tmp_path):
    from pmastro.dehaze._io import write_outputs
    from pmastro.io import read_exr

    sr = np.full((2, 5, 6), 0.1)
    sr[:, 2, 3] = np.nan
    flags = np.zeros((5, 6), np.uint8)
    flags[2, 3] = 1
    paths = write_outputs(tmp_path / "o.exr", sr, sr * 0.1, flags, ["B02", "B03"], {"a": 1})
    ch, md = read_exr(paths["sr"])
    assert md["bands"] == "B02,B03" and ch["nodata"][2, 3] == 1 and ch["nodata"][0, 0] == 0
    np.testing.assert_allclose(ch["B03"][0, 0], 0.1, rtol=1e-6)
    assert json.loads(paths["json"].read_text()) == {"a": 1}
    sc = read_scene(paths["sr"], sensor_default="sentinel2_msi")
    assert np.isnan(sc.toa[:, 2, 3]).all() and sc.band_names == ["B02", "B03"]
