"""Volumes from nibabel, SimpleITK and ITK images carry their geometry: each loader gives the
volume (HU, spacing, origin, direction) and the DRR that lfdrr's own file reader gives for the
same file, on an oblique, anisotropic grid; ``from_numpy`` warns when the array order looks
swapped."""

import warnings

import itk
import nibabel as nib
import numpy as np
import pytest
import SimpleITK as sitk

import lfdrr

SPACING = (1.5, 1.25, 3.0)
ORIGIN = (-31.0, 12.5, -40.0)


def rotation(deg_z: float, deg_x: float) -> np.ndarray:
    """A proper rotation: about z, then about x (an oblique acquisition)."""
    a, b = np.radians(deg_z), np.radians(deg_x)
    rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    rx = np.array([[1, 0, 0], [0, np.cos(b), -np.sin(b)], [0, np.sin(b), np.cos(b)]])
    return rz @ rx


DIRECTION = rotation(25.0, -10.0)


@pytest.fixture(scope="module")
def hu_xyz():
    """The phantom's HU as ``[i, j, k]`` (an anisotropic box once SPACING is applied)."""
    return lfdrr.Volume.phantom(8.0).to_numpy("xyz")


def assert_same_volume(a: lfdrr.Volume, b: lfdrr.Volume):
    assert a.shape == b.shape
    np.testing.assert_allclose(a.spacing_mm, b.spacing_mm, rtol=1e-6)
    np.testing.assert_allclose(a.origin_mm, b.origin_mm, atol=1e-4)
    np.testing.assert_allclose(a.direction, b.direction, atol=1e-6)
    np.testing.assert_array_equal(a.to_numpy(), b.to_numpy())


def assert_same_drr(a: lfdrr.Volume, b: lfdrr.Volume):
    """Exact (Siddon) DRRs of both at one pose: equal to float32 rounding."""
    g = lfdrr.Geometry(pixels=48, field_mm=220)
    pose = [2, -3, 5, 4, -2, 3]
    da = lfdrr.render(a, pose, g, method="exact")[0]
    db = lfdrr.render(b, pose, g, method="exact")[0]
    assert da.sum() > 10, "the DRR sees the phantom"
    rel = np.linalg.norm(da - db) / np.linalg.norm(db)
    assert rel < 1e-5 and np.abs(da - db).max() < 1e-3, (rel, np.abs(da - db).max())


def lps_to_ras_affine() -> np.ndarray:
    """The NIfTI (RAS) affine of the grid SPACING / ORIGIN / DIRECTION (LPS)."""
    flip = np.diag([-1.0, -1.0, 1.0])
    affine = np.eye(4)
    affine[:3, :3] = flip @ DIRECTION @ np.diag(SPACING)
    affine[:3, 3] = flip @ np.array(ORIGIN)
    return affine


def test_nibabel_image_gives_the_volume_and_drr_of_the_file(hu_xyz, tmp_path, adapter):
    # Stored as int16 with a slope and an intercept, as scanners write them.
    raw = np.round((hu_xyz + 1024.0) / 2.0).astype(np.int16)
    img = nib.Nifti1Image(raw, lps_to_ras_affine())
    img.header.set_slope_inter(2.0, -1024.0)
    path = tmp_path / "oblique.nii.gz"
    nib.save(img, path)

    from_file = lfdrr.read_ct(path)
    loaded = lfdrr.Volume.from_nibabel(nib.load(path))
    assert_same_volume(loaded, from_file)
    np.testing.assert_allclose(loaded.spacing_mm, SPACING, rtol=1e-6)
    np.testing.assert_allclose(loaded.origin_mm, ORIGIN, atol=1e-4)
    np.testing.assert_allclose(loaded.direction, DIRECTION, atol=1e-6)
    assert_same_drr(loaded, from_file)

    # What the loader saves a user from: nibabel's array with lfdrr's default order, or the
    # RAS affine taken as LPS, each give another DRR about the same isocenter.
    data = np.asanyarray(nib.load(path).dataobj)
    swapped = lfdrr.Volume.from_numpy(data, SPACING, ORIGIN, DIRECTION)
    ras = lps_to_ras_affine()
    mirrored = lfdrr.Volume.from_numpy(data, SPACING, ras[:3, 3], ras[:3, :3] / SPACING, order="xyz")
    g = lfdrr.Geometry(pixels=48, field_mm=220, isocenter_mm=from_file.center_mm)
    ref = lfdrr.render(from_file, [0] * 6, g, method="exact")[0]
    for wrong in (swapped, mirrored):
        d = lfdrr.render(wrong, [0] * 6, g, method="exact")[0]
        assert np.linalg.norm(d - ref) / np.linalg.norm(ref) > 0.05


def test_nibabel_refusals(hu_xyz):
    with pytest.raises(TypeError, match="nibabel image"):
        lfdrr.Volume.from_nibabel(hu_xyz)
    sheared = np.eye(4)
    sheared[0, 1] = 0.5
    with pytest.raises(ValueError, match="right angles"):
        lfdrr.Volume.from_nibabel(nib.Nifti1Image(hu_xyz, sheared))
    two = np.stack([hu_xyz, hu_xyz], axis=-1)
    with pytest.raises(ValueError, match="3-D"):
        lfdrr.Volume.from_nibabel(nib.Nifti1Image(two, np.eye(4)))
    # One volume in a 4-D file is a 3-D image.
    one = lfdrr.Volume.from_nibabel(nib.Nifti1Image(hu_xyz[..., None], np.eye(4)))
    assert one.shape == hu_xyz.shape


def sitk_image(hu_xyz) -> "sitk.Image":
    img = sitk.GetImageFromArray(np.ascontiguousarray(np.transpose(hu_xyz, (2, 1, 0))))
    img.SetSpacing(SPACING)
    img.SetOrigin(ORIGIN)
    img.SetDirection(tuple(DIRECTION.ravel()))
    return img


def test_sitk_image_gives_the_volume_and_drr_of_the_file(hu_xyz, tmp_path, adapter):
    path = tmp_path / "oblique.mha"
    sitk.WriteImage(sitk_image(hu_xyz), str(path))
    from_file = lfdrr.read_ct(path)
    loaded = lfdrr.Volume.from_sitk(sitk.ReadImage(str(path)))
    assert_same_volume(loaded, from_file)
    np.testing.assert_allclose(loaded.direction, DIRECTION, atol=1e-6)
    assert_same_drr(loaded, from_file)


def test_sitk_refusals(hu_xyz):
    with pytest.raises(TypeError, match="SimpleITK.Image"):
        lfdrr.Volume.from_sitk(hu_xyz)
    with pytest.raises(ValueError, match="3-D scalar"):
        lfdrr.Volume.from_sitk(sitk.Image(8, 8, sitk.sitkFloat32))
    with pytest.raises(ValueError, match="3-D scalar"):
        lfdrr.Volume.from_sitk(sitk.Image([8, 8, 8], sitk.sitkVectorFloat32, 2))


def test_itk_image_gives_the_volume_and_drr_of_the_file(hu_xyz, tmp_path, adapter):
    img = itk.image_from_array(np.ascontiguousarray(np.transpose(hu_xyz, (2, 1, 0))))
    img.SetSpacing(SPACING)
    img.SetOrigin(ORIGIN)
    img.SetDirection(itk.matrix_from_array(DIRECTION))
    path = tmp_path / "oblique.mha"
    itk.imwrite(img, str(path))
    from_file = lfdrr.read_ct(path)
    loaded = lfdrr.Volume.from_itk(itk.imread(str(path)))
    assert_same_volume(loaded, from_file)
    assert_same_volume(lfdrr.Volume.from_itk(img), from_file)
    assert_same_drr(loaded, from_file)
    with pytest.raises(TypeError, match="itk.Image"):
        lfdrr.Volume.from_itk(hu_xyz)


def test_from_numpy_is_quiet_in_the_right_order(hu_xyz):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        lfdrr.Volume.from_numpy(hu_xyz, SPACING, order="xyz")
        lfdrr.Volume.from_numpy(np.transpose(hu_xyz, (2, 1, 0)), SPACING)
        # A chest-like grid (fine in-plane, thick slices) in its right order.
        lfdrr.Volume.from_numpy(np.zeros((20, 128, 128), np.int16), (1.4, 1.4, 12.0))
    with pytest.warns(UserWarning, match=r"28 x 179 x 1536 mm"):
        lfdrr.Volume.from_numpy(np.zeros((20, 128, 128), np.int16), (1.4, 1.4, 12.0), order="xyz")
