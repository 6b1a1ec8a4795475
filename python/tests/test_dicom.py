"""lfdrr's DICOM CT reader against files it did not write: a series built here with pydicom
(4 columns, 3 rows, PixelSpacing 0.5\\2.0 = row spacing, column spacing; two slices 3 mm apart
along the normal of an oblique orientation; rescale slope 2, intercept -1000), and pydicom's own
CT test slice (CT_small.dcm). Expected spacing, axes, origin and HU are computed from the DICOM
attributes here, with pydicom reading the pixels."""

import numpy as np
import pydicom  # python/test.sh installs it; missing, these tests fail (never skip)
from pydicom.dataset import Dataset, FileMetaDataset
from pydicom.uid import CTImageStorage, ExplicitVRLittleEndian, generate_uid

import lfdrr


def rotation(deg_z, deg_x):
    z, x = np.radians(deg_z), np.radians(deg_x)
    rz = np.array([[np.cos(z), -np.sin(z), 0], [np.sin(z), np.cos(z), 0], [0, 0, 1]])
    rx = np.array([[1, 0, 0], [0, np.cos(x), -np.sin(x)], [0, np.sin(x), np.cos(x)]])
    return rz @ rx


def write_slice(path, stored, ipp, iop, series, frame, number):
    meta = FileMetaDataset()
    meta.MediaStorageSOPClassUID = CTImageStorage
    meta.MediaStorageSOPInstanceUID = generate_uid()
    meta.TransferSyntaxUID = ExplicitVRLittleEndian
    ds = Dataset()
    ds.file_meta = meta
    ds.SOPClassUID = CTImageStorage
    ds.SOPInstanceUID = meta.MediaStorageSOPInstanceUID
    ds.Modality = "CT"
    ds.SeriesInstanceUID = series
    ds.StudyInstanceUID = series
    ds.FrameOfReferenceUID = frame
    ds.InstanceNumber = number
    ds.Rows, ds.Columns = stored.shape
    ds.PixelSpacing = [0.5, 2.0]  # row spacing (between rows), column spacing (between columns)
    ds.SliceThickness = 3.0
    ds.ImageOrientationPatient = [float(v) for v in iop]
    ds.ImagePositionPatient = [float(v) for v in ipp]
    ds.SamplesPerPixel = 1
    ds.PhotometricInterpretation = "MONOCHROME2"
    ds.BitsAllocated = 16
    ds.BitsStored = 16
    ds.HighBit = 15
    ds.PixelRepresentation = 1
    ds.RescaleSlope = 2
    ds.RescaleIntercept = -1000
    ds.PixelData = stored.astype("<i2").tobytes()
    ds.save_as(path, enforce_file_format=True)


def test_a_hand_built_oblique_series(tmp_path):
    r = rotation(30.0, 20.0)
    row_dir, col_dir, normal = r[:, 0], r[:, 1], r[:, 2]
    ipp0 = np.array([10.0, -20.0, 30.0])
    series, frame = generate_uid(), generate_uid()
    stored = [np.arange(12, dtype=np.int16).reshape(3, 4) * 7 + 100 * s for s in range(2)]
    # Written in the reverse order and with shuffled names: the reader sorts along the normal.
    for s in (1, 0):
        write_slice(tmp_path / f"img{7 - s}.dcm", stored[s], ipp0 + 3.0 * s * normal,
                    list(row_dir) + list(col_dir), series, frame, s + 1)
    v = lfdrr.read_ct(tmp_path)
    assert v.shape == (4, 3, 2)  # columns (i), rows (j), slices (k)
    assert np.allclose(v.spacing_mm, (2.0, 0.5, 3.0), atol=1e-9), v.spacing_mm
    assert np.allclose(v.direction, np.column_stack([row_dir, col_dir, normal]), atol=1e-6)
    assert np.allclose(v.origin_mm, ipp0, atol=1e-6)
    hu = v.to_numpy()  # [k, j, i]
    for s in range(2):
        want = stored[s].astype(np.float64) * 2 - 1000  # pixel [row j, column i]
        assert np.array_equal(hu[s], want.astype(np.float32)), (s, hu[s], want)
    # The centre of the voxel box: origin + sum over axes of spacing * (n - 1) / 2.
    n = np.array([4, 3, 2], dtype=float)
    centre = ipp0 + r @ (np.array([2.0, 0.5, 3.0]) * (n - 1) / 2)
    assert np.allclose(v.center_mm, centre, atol=1e-6)


def test_pydicoms_ct_small(tmp_path):
    import shutil

    from pydicom.data import get_testdata_file

    src = get_testdata_file("CT_small.dcm")
    shutil.copy(src, tmp_path / "CT_small.dcm")
    ds = pydicom.dcmread(src)
    v = lfdrr.read_ct(tmp_path)
    assert v.shape == (ds.Columns, ds.Rows, 1)
    row_sp, col_sp = (float(x) for x in ds.PixelSpacing)
    assert np.allclose(v.spacing_mm[:2], (col_sp, row_sp))
    assert np.allclose(v.spacing_mm[2], float(ds.SliceThickness))
    iop = np.array([float(x) for x in ds.ImageOrientationPatient])
    assert np.allclose(v.direction[:, 0], iop[:3]) and np.allclose(v.direction[:, 1], iop[3:])
    assert np.allclose(v.origin_mm, [float(x) for x in ds.ImagePositionPatient])
    hu = ds.pixel_array.astype(np.float64) * float(ds.RescaleSlope) + float(ds.RescaleIntercept)
    assert np.array_equal(v.to_numpy()[0], hu.astype(np.float32))
    # And it renders: an exact DRR of a 5 mm slab (an odd row count, so that the middle row's
    # rays run inside it), finite and not empty.
    d = lfdrr.render(v, [0] * 6, lfdrr.Geometry(pixels=(32, 31)), method="exact")
    assert np.isfinite(d).all() and d[0, 15].max() > 0
