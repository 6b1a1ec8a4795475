"""HU calibration from Python: a table (a built-in name, a CSV file or an array of points)
changes every DRR as the same table does in the CLI, and a light field refuses a CT under
another calibration than it was baked with."""

import numpy as np
import pytest

import lfdrr


def test_tables_change_the_drr_as_their_points_say(tmp_path, adapter):
    vol = lfdrr.Volume.phantom(8.0)
    assert vol.hu_table == "water"
    g = lfdrr.Geometry(pixels=32, field_mm=300)
    water = lfdrr.render(vol, [0] * 6, g, method="exact", quantity="wepl")[0]
    twice = vol.with_hu_table(np.array([[-1000.0, 0.0], [3000.0, 8.0]]))
    doubled = lfdrr.render(twice, [0] * 6, g, method="exact", quantity="wepl")[0]
    assert water.sum() > 1000
    assert abs(doubled.sum() / water.sum() - 2) < 1e-6 and np.abs(doubled - 2 * water).max() < 1e-3
    csv = tmp_path / "twice.csv"
    csv.write_text("hu,density_g_cm3\n-1000,0\n3000,8\n")
    from_csv = lfdrr.render(vol.with_hu_table(csv), [0] * 6, g, method="exact", quantity="wepl")[0]
    np.testing.assert_array_equal(from_csv, doubled)
    assert vol.with_hu_table(str(csv)).hu_table == str(csv)
    with pytest.raises(ValueError, match=r"`hu-table`: `nope` is neither a built-in table \(water, bilinear\)"):
        vol.with_hu_table("nope")
    with pytest.raises(ValueError, match="HU must increase strictly"):
        vol.with_hu_table([[0, 1], [0, 2]])


def test_a_field_refuses_a_ct_under_another_calibration(tmp_path, adapter):
    vol = lfdrr.Volume.phantom(8.0).with_hu_table("bilinear")
    lf = lfdrr.bake(vol, tmp_path / "bilinear.zarr", budget="1MiB", progress=False)
    assert lf.info["ct"]["hu_calibration"].startswith("table:")
    with pytest.raises(lfdrr.FormatError, match="HU calibration"):
        lfdrr.LightField.open(tmp_path / "bilinear.zarr", ct=lfdrr.Volume.phantom(8.0))
    again = lfdrr.LightField.open(tmp_path / "bilinear.zarr", ct=vol)
    # Its ray-march fallback integrates the same calibration as the bake.
    g = lfdrr.Geometry(pixels=24)
    far = [0, 0, 0, 25, 0, 0]
    fb = again.render([far], g, fallback="raymarch")[0]
    np.testing.assert_array_equal(fb, lfdrr.render(vol, far, g)[0])
