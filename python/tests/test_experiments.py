"""lfdrr.experiments: the library's experiments from Python, on the blob CT with a tiny detector.
What they return is what their reports and CSVs hold, and their options are checked with the
CLI's words."""

import csv

import nibabel as nib
import numpy as np
import pytest

import lfdrr

# A tiny registration run: one target, one view, a 32² detector, no landscapes.
TINY = dict(pixels=32, targets=1, views=[1], landscape_steps=0, landscape_2d_steps=0)


def written_to(tmp_path):
    """The report, CSV and work folder of a run, in ``tmp_path``."""
    return dict(work_dir=tmp_path / "work", out=tmp_path / "r.md", csv=tmp_path / "r.csv")


def test_registration_returns_the_rows_of_its_csv(ct_files, tmp_path, adapter):
    ct = ct_files["plain"][0]
    out = lfdrr.experiments.registration(
        ct,
        downsample=1,
        methods=["raymarch", "2pp:1MiB"],
        starts=2,
        start_mtre_max=8.0,
        bootstrap=50,
        **TINY,
        **written_to(tmp_path),
        landscapes_csv=tmp_path / "l.csv",
        landscapes_2d_csv=tmp_path / "l2.csv",
    )
    rows = out["rows"]
    assert len(rows) == 2 * 1 * 2, "methods x targets x starts"
    with open(tmp_path / "r.csv") as f:
        written = list(csv.DictReader(f))
    assert [r["method"] for r in rows] == [w["method"] for w in written]
    for r, w in zip(rows, written):
        assert r["mtre"] == pytest.approx(float(w["mtre_mm"]), abs=1e-4)
        assert r["drrs"] == int(w["drrs"])
        # The protocol's starts: start k of 2 at initial mTRE (k + 0.5) / 2 x 8 mm.
        assert r["mtre_start"] == pytest.approx(8.0 * (r["start"] + 0.5) / 2, abs=1e-3)
    assert {r["method"] for r in rows} == {"ray-march r16float h 0.5", "2PP 1 MiB"}
    first = (tmp_path / "r.md").read_text().splitlines()[2]
    assert first.startswith("Written by `lfdrr.experiments.registration('"), first
    assert out["seconds"] > 0
    # No landscapes asked for: no landscape CSVs.
    assert not (tmp_path / "l.csv").exists() and not (tmp_path / "l2.csv").exists()


def test_a_registration_start_outside_the_space_is_moved_in(tmp_path, adapter):
    """On the 8 mm phantom the protocol's third start (16.7 mm of initial mTRE) lies outside the
    reference space's 10 degrees: the experiment moves it in, as its report says, and the
    nearer starts stay where they were."""
    vol = lfdrr.Volume.phantom(8.0)
    ras = np.diag([-1.0, -1.0, 1.0])
    affine = np.eye(4)
    affine[:3, :3] = ras @ vol.direction @ np.diag(vol.spacing_mm)
    affine[:3, 3] = ras @ np.array(vol.origin_mm)
    ct = tmp_path / "ct.nii.gz"
    nib.save(nib.Nifti1Image(vol.to_numpy("xyz"), affine), ct)
    out = lfdrr.experiments.registration(
        ct, methods=["2pp:1MiB"], starts=3, **TINY, **written_to(tmp_path)
    )
    assert [r["start_clamped"] for r in out["rows"]] == [False, False, True], out["rows"]
    assert out["rows"][2]["mtre_start"] == pytest.approx(20.0 * 2.5 / 3, abs=1e-3)


def test_view_dependence_returns_its_reports_numbers(ct_files, tmp_path, adapter):
    ct = ct_files["plain"][0]
    outcomes = lfdrr.experiments.view_dependence(
        ct,
        downsample=1,
        budgets="256KiB",
        pixels=16,
        pose="0.5,-0.5,0,2,-1,1",
        shift_mm=1.0,
        rotate_deg=1.0,
        work_dir=tmp_path / "work",
        out=tmp_path / "v.md",
        csv=tmp_path / "v.csv",
    )
    assert [o["name"] for o in outcomes] == ["2PP", "DPP", "DPP equal-area"]
    with open(tmp_path / "v.csv") as f:
        alls = [w for w in csv.DictReader(f) if w["frame"] == "all"]
    for o, w in zip(outcomes, alls, strict=True):
        assert len(o["per_frame"]) == 13, "the first frame, 6 shifts, 4 rotations, 2 of both"
        assert o["spread_mm"] == pytest.approx(float(w["spread_mm"]), rel=1e-9)
        assert o["all"]["rel_l2"] == pytest.approx(float(w["rel_l2_vs_raymarch"]), rel=1e-9)
        assert 0 < o["all"]["rel_l2"] < 0.2
    assert (tmp_path / "work" / "std-maps.npy").is_file()


def test_options_are_checked_by_the_library(tmp_path):
    with pytest.raises(ValueError, match="unknown field `colour`"):
        lfdrr.experiments.registration(tmp_path / "ct.mha", colour="red")
    with pytest.raises(ValueError, match=r"invalid parameter `views`: `3`: 1 or 2"):
        lfdrr.experiments.registration(tmp_path / "ct.mha", views=[1, 3])
    with pytest.raises(ValueError, match="kind `bench`"):
        lfdrr._lfdrr.run_experiment("bench", "{}", "x")
