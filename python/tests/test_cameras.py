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
