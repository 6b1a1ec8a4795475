"""The shared refusal table (tests/refusals.json) through the Python package: every case is
refused with the library's words, as the CLI and the service refuse it."""

import json
import math
import pathlib

import numpy as np
import pytest

import lfdrr

from test_dicom import write_plan

TABLE = json.loads(
    (pathlib.Path(__file__).resolve().parents[2] / "tests" / "refusals.json").read_text()
)


@pytest.fixture(scope="module")
def field(tmp_path_factory, adapter):
    """A tiny 2PP field of the phantom at 8 mm, baked at gantry 0 about its centre."""
    d = tmp_path_factory.mktemp("refusals")
    vol = lfdrr.Volume.phantom(8.0)
    lf = lfdrr.bake(vol, d / "phantom.zarr", budget="2MiB", progress=False)
    return vol, lf, d


def request(case_id, vol, lf, d):
    """The case's request, made through the package."""
    pose = [0.0] * 6
    if case_id == "mu_water-negative":
        return lambda: lfdrr.render(vol, pose, mu_water=-1.0)
    if case_id == "mu_water-nan":
        return lambda: lf.render(pose, mu_water=math.nan)
    if case_id == "three-views":
        img = np.zeros((64, 64), dtype=np.float32)
        return lambda: lfdrr.register([img, img, img], ct=vol)
    if case_id == "energy-out-of-range":
        return lambda: lfdrr.render(vol, pose, energy_kev=200.0)
    if case_id == "wepl-of-a-spectrum":
        return lambda: lfdrr.render(vol, pose, spectrum="70kvp", quantity="wepl")
    if case_id == "energy-from-a-one-material-field":
        return lambda: lf.render(pose, lfdrr.Geometry(pixels=32), energy_kev=60.0)
    if case_id == "pixels-over-limit":
        return lambda: lfdrr.Geometry(pixels=20000)
    if case_id == "plan-of-another-frame":
        plan = d / "lat.dcm"
        write_plan(plan, "2.25.7", 90.0, vol.center_mm)
        g = lfdrr.Geometry.from_plan(plan, "LAT", pixels=32)
        return lambda: lf.render(pose, g)
    if case_id == "pose-outside-refuse":
        return lambda: lf.render([0, 0, 0, 0, 0, 60], lfdrr.Geometry(pixels=32), fallback="refuse")
    if case_id == "detector-inside-ct":
        return lambda: lf.render(pose, lfdrr.Geometry(pixels=32, sid_mm=1050.0))
    if case_id == "experiment-method":
        return lambda: lfdrr.experiments.registration(d / "ct.mha", methods=["2pp"])
    raise AssertionError(f"refusals.json case `{case_id}` has no Python request: add one")


@pytest.mark.parametrize("case", TABLE["cases"], ids=[c["id"] for c in TABLE["cases"]])
def test_the_package_refuses_with_the_table_words(case, field):
    if "python" in case.get("not_in", {}):
        pytest.skip(case["not_in"]["python"])
    vol, lf, d = field
    call = request(case["id"], vol, lf, d)
    with pytest.raises(ValueError) as e:
        call()
    for fragment in case["message"]:
        assert fragment in str(e.value), f"{case['id']}: `{e.value}` lacks `{fragment}`"
    print(f"{case['id']}: {type(e.value).__name__}: {e.value}")
