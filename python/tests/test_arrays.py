"""Arrays the way Python users hold them: a list of rows is one X-ray, a boolean mask is a
mask, ``contains`` answers a batch of poses at once, ``info`` holds numbers, and ``repr``
speaks Python."""

import numpy as np
import pytest

import lfdrr


@pytest.fixture(scope="module")
def field(tmp_path_factory, adapter):
    d = tmp_path_factory.mktemp("arrays")
    vol = lfdrr.Volume.phantom(8.0)
    return vol, lfdrr.bake(vol, d / "phantom.zarr", budget="2MiB", progress=False)


def test_contains_answers_a_batch(field):
    _, lf = field
    poses = np.array([[0, 0, 0, 0, 0, 0], [30, 0, 0, 0, 0, 0], [0, 0, 0, 5, -5, 3], [0, 0, 0, 0, 0, 40]])
    covered = lf.contains(poses)
    assert covered.dtype == np.bool_ and covered.tolist() == [True, False, True, False]
    # One pose is one bool, the batch's answers are the single ones.
    assert lf.contains(poses[0]) is True and lf.contains(poses[1]) is False
    assert [lf.contains(p) for p in poses] == covered.tolist()
    # The covered ones render; the batch with all of them is refused naming the bound.
    assert lf.render(poses[covered], lfdrr.Geometry(pixels=16)).shape == (2, 16, 16)
    with pytest.raises(lfdrr.OutOfSpaceError, match="pose 30,0,0,0,0,0: rotation"):
        lf.render(poses, lfdrr.Geometry(pixels=16))


def test_a_list_of_rows_is_one_xray_and_a_bool_mask_is_a_mask(field):
    vol, _ = field
    g = lfdrr.Geometry(pixels=32)
    truth = [1, -1, 0.5, 3, -2, 1]
    xray = lfdrr.render(vol, truth, g)[0]
    args = dict(ct=vol, method="raymarch", geometry=g, levels=[1], max_drrs=40)
    as_array = lfdrr.register(xray, **args)
    as_rows = lfdrr.register(xray.tolist(), **args)
    assert as_rows["pose"] == as_array["pose"], "the same registration"
    inside = np.zeros(xray.shape, bool)
    inside[4:28, 4:28] = True
    masked_bool = lfdrr.register(xray, masks=inside, **args)
    masked_float = lfdrr.register(xray, masks=inside.astype(np.float32), **args)
    assert masked_bool["pose"] == masked_float["pose"]
    assert masked_bool["pose"] != as_array["pose"], "the mask weighs the similarity"


def test_info_holds_numbers_and_repr_speaks_python(field):
    _, lf = field
    est = lf.info["error_estimate"]
    assert isinstance(est["eps1_mean_dev_mm"], float) and isinstance(est["rays"], int)
    g = lfdrr.Geometry(sad_mm=900, pixels=(64, 48), pitch_mm=0.5)
    r = repr(g)
    assert "sad_mm=900.0" in r and "pixels=(64, 48)" in r and "pitch_mm=(0.5, 0.5)" in r, r
    assert "gantry_deg=None" in r and "Some(" not in r, r
    with pytest.raises(AttributeError):
        g.sad_mm = 1000  # read-only
