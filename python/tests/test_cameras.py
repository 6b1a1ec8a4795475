"""Cameras of the neighbours: a nanodrr camera (intrinsics and RAS placement) as an lfdrr
geometry and pose renders nanodrr's own DRR of the same CT, and the conversion goes back."""

import nibabel as nib
import numpy as np
import pytest
import torch
from nanodrr.camera import make_k_inv, make_rt_inv
from nanodrr.data import Subject
from nanodrr.drr import DRR

import lfdrr

SDD, DELX, DELY, X0, Y0, H, W = 1020.0, 6.0, 5.0, 12.0, -9.0, 48, 64


@pytest.fixture(scope="module")
def ct(tmp_path_factory):
    """The phantom at 4 mm as a NIfTI file (RAS affine, as nibabel and TorchIO hold it)."""
    vol = lfdrr.Volume.phantom(4.0)
    ras = np.diag([-1.0, -1.0, 1.0])
    affine = np.eye(4)
    affine[:3, :3] = ras @ vol.direction @ np.diag(vol.spacing_mm)
    affine[:3, 3] = ras @ np.array(vol.origin_mm)
    path = tmp_path_factory.mktemp("cameras") / "phantom.nii.gz"
    nib.save(nib.Nifti1Image(vol.to_numpy("xyz"), affine), path)
    return path


def nanodrr_view(subject, rotation, translation):
    rt_inv = make_rt_inv(
        torch.tensor([rotation], dtype=torch.float32),
        torch.tensor([translation], dtype=torch.float32),
        orientation="AP",
        isocenter=subject.isocenter,
    )
    drr = DRR.from_carm_intrinsics(SDD, DELX, DELY, X0, Y0, H, W)
    with torch.no_grad():
        image = drr(subject, rt_inv, n_samples=1500, backend="torch")[0, 0].numpy()
    k = torch.linalg.inv(drr.k_inv[0]).double().numpy()
    return image, k, rt_inv[0].double().numpy()


@pytest.mark.parametrize(
    "rotation,translation",
    [([0.0, 0.0, 0.0], [0.0, 850.0, 0.0]), ([12.0, -8.0, 20.0], [15.0, 800.0, -10.0])],
)
def test_a_nanodrr_camera_renders_nanodrrs_drr(ct, rotation, translation, adapter):
    # nanodrr's bilinear HU -> mu with mu_bone = 2 mu_water is lfdrr's mu_water (1 + HU/1000).
    subject = Subject.from_filepath(ct, mu_water=0.02, mu_bone=0.04, hu_bone=1000.0)
    theirs, k, rt_inv = nanodrr_view(subject, rotation, translation)
    geometry, pose = lfdrr.cameras.from_pinhole(
        k, SDD, W, H, rt_inv, near_mm=subject.isocenter.double().numpy()
    )
    vol = lfdrr.read_ct(ct)
    ours = {
        m: lfdrr.render(vol, pose, geometry, method=m)[0] for m in ("exact", "raymarch")
    }
    assert theirs.sum() > 50, "nanodrr's view sees the phantom"
    for method, img in ours.items():
        cc = np.corrcoef(img.ravel(), theirs.ravel())[0, 1]
        rel = np.linalg.norm(img - theirs) / np.linalg.norm(theirs)
        ratio = img.sum() / theirs.sum()
        print(f"lfdrr {method} vs nanodrr: CC {cc:.5f}, rel L2 {rel:.2e}, sum ratio {ratio:.4f}")
        # The ray-march samples the CT trilinearly as nanodrr does: the same DRR to sampling
        # noise. The exact renderer integrates the voxels as constant cells: the voxel model's
        # difference, about 2% on the phantom's sharp edges.
        tol = {"raymarch": (0.99999, 1e-3, 1e-3), "exact": (0.998, 0.03, 0.01)}[method]
        assert cc > tol[0] and rel < tol[1] and abs(ratio - 1) < tol[2], (method, cc, rel, ratio)


def test_the_conversion_goes_back(ct):
    subject = Subject.from_filepath(ct)
    _, k, rt_inv = nanodrr_view(subject, [5.0, -3.0, 7.0], [4.0, 820.0, 6.0])
    geometry, pose = lfdrr.cameras.from_pinhole(k, SDD, W, H, rt_inv, near_mm=subject.isocenter.numpy())
    back = lfdrr.cameras.to_pinhole(geometry, pose)
    np.testing.assert_allclose(back["intrinsic"], k, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(back["world_from_camera"], rt_inv, atol=1e-6)
    assert (back["width"], back["height"], back["sdd_mm"]) == (W, H, SDD)
    k_inv = make_k_inv(SDD, DELX, DELY, X0, Y0, H, W).double()[0].numpy()
    np.testing.assert_allclose(np.linalg.inv(back["intrinsic"]), k_inv, atol=1e-12)


def test_camera_refusals(ct):
    subject = Subject.from_filepath(ct)
    _, k, rt_inv = nanodrr_view(subject, [0.0, 0.0, 0.0], [0.0, 850.0, 0.0])
    far = subject.isocenter.numpy() + np.array([0.0, 5000.0, 0.0])
    with pytest.raises(ValueError, match="between the source and the detector"):
        lfdrr.cameras.from_pinhole(k, SDD, W, H, rt_inv, near_mm=far)
    mirrored = rt_inv @ np.diag([-1.0, 1.0, 1.0, 1.0])
    with pytest.raises(ValueError, match="rigid motion"):
        lfdrr.cameras.from_pinhole(k, SDD, W, H, mirrored, near_mm=subject.isocenter.numpy())
    skewed = k.copy()
    skewed[0, 1] = 0.3
    with pytest.raises(ValueError, match="skew"):
        lfdrr.cameras.from_pinhole(skewed, SDD, W, H, rt_inv, near_mm=subject.isocenter.numpy())
    with pytest.raises(ValueError, match="isocenter"):
        lfdrr.Geometry(pixels=8).to_camera()


def marker_ct(offset_mm):
    """Air with one 8 mm cube of bone centred at ``offset_mm`` (LPS) from the origin."""
    hu = np.full((40, 40, 40), -1000.0, np.float32)  # [z, y, x], 4 mm voxels, centred
    i, j, k = ((np.asarray(offset_mm) + 78.0) / 4.0).round().astype(int)
    hu[k - 1:k + 1, j - 1:j + 1, i - 1:i + 1] = 1000.0
    centre = -78.0 + 4.0 * np.array([i - 0.5, j - 0.5, k - 0.5])
    return lfdrr.Volume.from_numpy(hu, (4.0, 4.0, 4.0), origin_mm=(-78.0, -78.0, -78.0)), centre


def projected_pixel(point, primary, secondary, sid, sod, cols, rows, pitch):
    """Where DICOM PS3.3 C.8.7.5 puts ``point``'s image, written out from its definitions: the
    detector's direction from the isocenter (origin), 0 anterior (LPS -y), +primary toward the
    patient's left (+x), +secondary toward the head (+z); the source opposite."""
    a, b = np.radians(primary), np.radians(secondary)
    d = np.array([np.sin(a) * np.cos(b), -np.cos(a) * np.cos(b), np.sin(b)])
    source = -sod * d
    hit = source + (point - source) * sid / np.dot(point - source, d)
    # Image columns as a camera at the source sees them: in the transverse plane (the
    # angulation tilts the rows only), toward the patient's right (-x) at 0/0; rows down the
    # beam's right-handed complement (toward the feet at 0/0).
    across = np.cross(d, [0.0, 0.0, 1.0])
    across /= np.linalg.norm(across)
    down = np.cross(d, across)
    centre = source + sid * d
    return (np.dot(hit - centre, across) / pitch + cols / 2 - 0.5,
            np.dot(hit - centre, down) / pitch + rows / 2 - 0.5)


@pytest.mark.parametrize("primary,secondary", [(0.0, 0.0), (30.0, 0.0), (-45.0, 20.0), (120.0, -25.0)])
def test_positioner_angles_project_where_the_standard_says(primary, secondary, adapter):
    offset = np.array([24.0, -16.0, 32.0])
    ct, centre = marker_ct(offset)
    # Pixels fine enough that sampling the marker's sharp-edged image at their centres moves
    # its centroid by less than the bar (at 1.5 mm it moves 0.2 pixels).
    sid, sod, cols, rows, pitch = 1200.0, 800.0, 288, 240, 0.5
    geometry, pose = lfdrr.cameras.from_positioner(primary, secondary, sid, sod, (0.0, 0.0, 0.0),
                                                   (cols, rows), pitch)
    drr = lfdrr.render(ct, pose, geometry, method="exact")[0]
    v, u = np.mgrid[0:rows, 0:cols]
    got = ((drr * u).sum() / drr.sum(), (drr * v).sum() / drr.sum())
    want = projected_pixel(centre, primary, secondary, sid, sod, cols, rows, pitch)
    print(f"{primary}/{secondary}: marker at {got}, the standard's {want}")
    assert np.hypot(got[0] - want[0], got[1] - want[1]) < 0.15, (got, want)
    back = lfdrr.cameras.to_positioner(geometry, pose)
    assert abs(back["primary_deg"] - primary) < 1e-9 and abs(back["secondary_deg"] - secondary) < 1e-9
    np.testing.assert_allclose(back["isocenter_mm"], 0.0, atol=1e-9)
    assert back["pixels"] == (cols, rows)
    np.testing.assert_allclose([back["sid_mm"], back["sod_mm"]], [sid, sod], rtol=1e-12)


def test_a_transverse_c_arm_is_the_gantry_half_a_turn_on(adapter):
    # Secondary 0: the C-arm's source is where an IEC gantry at primary + 180 puts it, and the
    # images agree with lfdrr's own gantry geometry (computed through the beam frame instead).
    ct = lfdrr.Volume.phantom(6.0)
    iso = ct.center_mm
    for primary in [0.0, 70.0, -130.0]:
        geometry, pose = lfdrr.cameras.from_positioner(primary, 0.0, 1500.0, 1000.0, iso, 64, 3.0)
        drr = lfdrr.render(ct, pose, geometry, method="exact")[0]
        gantry = (primary + 180.0) % 360.0
        native = lfdrr.Geometry(sad_mm=1000.0, sid_mm=1500.0, pixels=64, pitch_mm=3.0,
                                gantry_deg=gantry, isocenter_mm=tuple(iso))
        ref = lfdrr.render(ct, [0.0] * 6, native, method="exact")[0]
        rel = np.linalg.norm(drr - ref) / np.linalg.norm(ref)
        assert rel < 1e-5, (primary, rel)


def test_an_xa_dataset_gives_its_positioner_geometry_and_refusals():
    from pydicom.dataset import Dataset
    ds = Dataset()
    ds.PositionerPrimaryAngle, ds.PositionerSecondaryAngle = 35.5, -12.0
    ds.DistanceSourceToDetector, ds.DistanceSourceToPatient = 1180.0, 790.0
    ds.ImagerPixelSpacing, ds.Rows, ds.Columns = [0.4, 0.3], 600, 800
    g, pose = lfdrr.cameras.from_xa(ds, (1.0, 2.0, 3.0))
    g2, pose2 = lfdrr.cameras.from_positioner(35.5, -12.0, 1180.0, 790.0, (1.0, 2.0, 3.0),
                                              (800, 600), (0.3, 0.4))
    assert g.pixels == g2.pixels == (800, 600) and g.pitch_mm == g2.pitch_mm == (0.3, 0.4)
    np.testing.assert_array_equal(pose, pose2)
    del ds.DistanceSourceToPatient
    with pytest.raises(ValueError, match="DistanceSourceToPatient: missing"):
        lfdrr.cameras.from_xa(ds, (0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="secondary_deg"):
        lfdrr.cameras.from_positioner(0.0, 95.0, 1200.0, 800.0, (0, 0, 0), 64, 1.0)
    with pytest.raises(ValueError, match="sod_mm"):
        lfdrr.cameras.from_positioner(0.0, 0.0, 1200.0, 1300.0, (0, 0, 0), 64, 1.0)
    # The 0/0 camera turned a quarter about its beam: no positioner angles give it.
    rolled = np.array([[0.0, 1, 0, 0], [0, 0, -1, 800], [-1, 0, 0, 0], [0, 0, 0, 1]])
    g, pose = lfdrr.Geometry.from_camera(rolled, 1200.0, 64, 1.0, (0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="about the beam"):
        lfdrr.cameras.to_positioner(g, pose)
