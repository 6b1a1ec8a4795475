"""Load a CT with SimpleITK or nibabel, hand it to lfdrr as numpy, render DRRs.

The conversions (lfdrr wants HU, LPS millimetres, and the direction's columns = voxel axes):

    SimpleITK (ITK is LPS already):
        img = sitk.ReadImage(path)
        hu = sitk.GetArrayFromImage(img)                       # [k, j, i]: order="zyx"
        vol = lfdrr.Volume.from_numpy(hu, img.GetSpacing(), img.GetOrigin(),
                                      np.array(img.GetDirection()).reshape(3, 3))

    nibabel (affines are RAS: flip the first two rows for LPS):
        img = nib.load(path)
        m = np.diag([-1.0, -1.0, 1.0]) @ img.affine[:3, :4]    # LPS from (i, j, k, 1)
        spacing = np.linalg.norm(m[:, :3], axis=0)
        vol = lfdrr.Volume.from_numpy(img.get_fdata(), spacing, m[:, 3], m[:, :3] / spacing,
                                      order="xyz")                # get_fdata() is [i, j, k]

Each way must give the DRR of `lfdrr.read_ct(path)` (lfdrr's own reader); this script checks
that and writes the DRRs as .npy.

    pip install SimpleITK nibabel      # either or both
    python examples/python/render_ct.py CT.nii.gz [--out drr.npy]
"""

import argparse

import numpy as np

import lfdrr


def via_simpleitk(path):
    import SimpleITK as sitk

    img = sitk.ReadImage(str(path))
    hu = sitk.GetArrayFromImage(img)
    return lfdrr.Volume.from_numpy(
        hu, img.GetSpacing(), img.GetOrigin(), np.array(img.GetDirection()).reshape(3, 3)
    )


def via_nibabel(path):
    import nibabel as nib

    img = nib.load(str(path))
    m = np.diag([-1.0, -1.0, 1.0]) @ img.affine[:3, :4]
    spacing = np.linalg.norm(m[:, :3], axis=0)
    return lfdrr.Volume.from_numpy(
        np.asanyarray(img.dataobj, dtype=np.float32), spacing, m[:, 3], m[:, :3] / spacing,
        order="xyz",
    )


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("ct")
    ap.add_argument("--out", default="drr.npy")
    ap.add_argument("--pixels", type=int, default=256)
    a = ap.parse_args()

    print("adapter:", lfdrr.adapter())
    ref = lfdrr.read_ct(a.ct)
    print("lfdrr.read_ct:", ref)
    geometry = lfdrr.Geometry(pixels=a.pixels)
    poses = np.array([[0, 0, 0, 0, 0, 0], [5, 0, -3, 10, 5, 0]], dtype=float)
    drr = lfdrr.render(ref, poses, geometry)
    np.save(a.out, drr)
    print(f"wrote {a.out}: {drr.shape} {drr.dtype}, line integral {drr.min():.3f}..{drr.max():.3f}")

    for name, load in (("SimpleITK", via_simpleitk), ("nibabel", via_nibabel)):
        try:
            vol = load(a.ct)
        except ImportError:
            print(f"{name}: not installed (pip install {name})")
            continue
        other = lfdrr.render(vol, poses, geometry)
        rel = np.linalg.norm(other - drr) / np.linalg.norm(drr)
        print(f"{name}: {vol}; DRR rel L2 against lfdrr's reader {rel:.2e}, "
              f"max |d| {np.abs(other - drr).max():.2e}")
        # The same voxels at the same place: the same DRR up to the last float bits (the
        # readers may round the affine differently).
        assert rel < 1e-5, f"{name}: the conversion is off (rel L2 {rel})"


if __name__ == "__main__":
    main()
