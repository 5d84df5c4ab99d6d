import pytest

from pmastro.dehaze import list_sensors, load_sensor


def test_three_sensors_load_with_ordered_bands():
    assert {"sentinel2_msi", "landsat8_oli", "rgb_camera"} <= set(list_sensors())
    s2 = load_sensor("sentinel2_msi")
    assert s2.band_names[:4] == ("B01", "B02", "B03", "B04")
    assert s2.band("b02").centre_nm == pytest.approx(492.4)
    for name in list_sensors():
        for b in load_sensor(name).bands:
            assert b.lower_nm < b.centre_nm < b.upper_nm


def test_aliases_select_in_given_order():
    l8 = load_sensor("landsat8_oli")
    assert [b.name for b in l8.select(["B04", "B03", "B02"])] == ["B4", "B3", "B2"]


def test_unknown_sensor_is_named():
    with pytest.raises(ValueError, match=r"unknown sensor 'modis'.*sentinel2_msi"):
        load_sensor("modis")


def test_bad_band_is_named():
    with pytest.raises(ValueError, match=r"band 'B99' is not a band of sensor 'landsat8_oli'"):
        load_sensor("landsat8_oli").band("B99")
    with pytest.raises(ValueError, match=r"more than once"):
        load_sensor("landsat8_oli").select(["B2", "B02"])


def test_bad_sensor_file(tmp_path):
    p = tmp_path / "x.toml"
    p.write_text('name = "x"\n[[bands]]\nname = "A"\ncentre_nm = 500\nlower_nm = 600\n'
                 'upper_nm = 700\n')
    with pytest.raises(ValueError, match=r"band #0 \(A\): lower_nm=600.0.*allowed"):
        load_sensor(p)
    p.write_text("name = [")
    with pytest.raises(ValueError, match="not valid TOML"):
        load_sensor(p)
