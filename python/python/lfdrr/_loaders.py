"""The array, spacing, origin and direction of another package's image, in lfdrr's convention.

``Volume.from_nibabel``, ``Volume.from_sitk`` and ``Volume.from_itk`` call these: each returns
the keyword arguments of ``Volume.from_numpy`` (LPS millimetres, ``direction`` columns the LPS
unit vectors of the voxel axes i, j, k), so a user never converts an affine by hand. The
packages are imported by the caller's objects only: none of them is a dependency of lfdrr.
"""

import numpy as np

# nibabel's world frame is RAS+ (x toward the patient's right, y anterior); DICOM's is LPS+
# (x toward the left, y posterior): LPS = diag(-1, -1, 1) RAS.
_RAS_TO_LPS = np.diag([-1.0, -1.0, 1.0])


def _three_d(array: np.ndarray, what: str) -> np.ndarray:
    """``array`` with trailing axes of length 1 dropped (a NIfTI's 4th dimension of one
    volume); anything but 3-D is a ``ValueError`` naming the shape."""
    while array.ndim > 3 and array.shape[-1] == 1:
        array = array[..., 0]
    if array.ndim != 3:
        raise ValueError(f"{what}: expected a 3-D image, got shape {array.shape}")
    return array


def _split_affine(linear: np.ndarray, what: str):
    """Spacing (column norms) and direction (unit columns) of a 3x3 voxel-to-LPS matrix;
    a shear or a zero axis is a ``ValueError``."""
    spacing = np.linalg.norm(linear, axis=0)
    if not np.all(np.isfinite(spacing)) or np.any(spacing <= 0):
        raise ValueError(f"{what}: the affine has a zero or non-finite voxel axis: {linear.tolist()}")
    direction = linear / spacing
    if not np.allclose(direction.T @ direction, np.eye(3), atol=1e-4):
        raise ValueError(
            f"{what}: the affine's voxel axes are not at right angles (a sheared grid), "
            "which a CT volume cannot be"
        )
    return tuple(float(s) for s in spacing), direction


def nibabel_args(img) -> dict:
    """``from_numpy`` arguments of a nibabel image (``Nifti1Image``, ``Nifti2Image``, any
    ``SpatialImage``): its scaled data (``img.dataobj``: slope and intercept applied) read as
    ``hu[i, j, k]``, and its RAS ``affine`` turned to LPS."""
    affine = getattr(img, "affine", None)
    dataobj = getattr(img, "dataobj", None)
    if affine is None or dataobj is None:
        raise TypeError(
            f"from_nibabel: expected a nibabel image (with .affine and .dataobj), got {type(img).__name__}"
        )
    affine = np.asarray(affine, dtype=np.float64)
    if affine.shape != (4, 4) or not np.all(np.isfinite(affine)):
        raise ValueError(f"from_nibabel: the affine is not a finite 4x4 matrix: {affine.tolist()}")
    lps = _RAS_TO_LPS @ affine[:3, :]
    spacing, direction = _split_affine(lps[:, :3], "from_nibabel")
    hu = _three_d(np.asanyarray(dataobj), "from_nibabel")
    return dict(hu=hu, spacing_mm=spacing, origin_mm=tuple(lps[:, 3]), direction=direction, order="xyz")


def sitk_args(image) -> dict:
    """``from_numpy`` arguments of a SimpleITK image: ``GetArrayFromImage`` (``hu[k, j, i]``)
    and the image's spacing, origin and direction (already LPS)."""
    import SimpleITK as sitk

    if not isinstance(image, sitk.Image):
        raise TypeError(f"from_sitk: expected a SimpleITK.Image, got {type(image).__name__}")
    direction = lambda: np.reshape(image.GetDirection(), (3, 3))
    return _itk_style("from_sitk", image, image.GetDimension(), sitk.GetArrayViewFromImage, direction)


def itk_args(image) -> dict:
    """``from_numpy`` arguments of an ITK image (``itk.Image``): ``array_view_from_image``
    (``hu[k, j, i]``) and the image's spacing, origin and direction (already LPS)."""
    import itk

    if not hasattr(image, "GetLargestPossibleRegion") or not hasattr(image, "GetDirection"):
        raise TypeError(f"from_itk: expected an itk.Image, got {type(image).__name__}")
    direction = lambda: itk.array_from_matrix(image.GetDirection())
    return _itk_style("from_itk", image, image.GetImageDimension(), itk.array_view_from_image, direction)


def _itk_style(what, image, dimension, array_of, direction) -> dict:
    """``from_numpy`` arguments of an ITK-style image (SimpleITK's or ITK's): ``array_of(image)``
    read as ``hu[k, j, i]``, and LPS geometry (``direction()``, 3x3); an image that is not 3-D
    with one component per pixel is a ``ValueError`` (checked before either is called)."""
    components = image.GetNumberOfComponentsPerPixel()
    if dimension != 3 or components != 1:
        raise ValueError(
            f"{what}: expected a 3-D scalar image, got {dimension}-D with "
            f"{components} components per pixel"
        )
    return dict(
        hu=array_of(image),
        spacing_mm=tuple(float(s) for s in image.GetSpacing()),
        origin_mm=tuple(float(o) for o in image.GetOrigin()),
        direction=np.asarray(direction(), dtype=np.float64),
        order="zyx",
    )
