"""lfdrr's DICOM CT reader against files it did not write: a series built here with pydicom
(4 columns, 3 rows, PixelSpacing 0.5\\2.0 = row spacing, column spacing; two slices 3 mm apart
along the normal of an oblique orientation; rescale slope 2, intercept -1000), and pydicom's own
CT test slice (CT_small.dcm). Expected spacing, axes, origin and HU are computed from the DICOM
attributes here, with pydicom reading the pixels."""

import numpy as np
import pytest
import pydicom  # python/test.sh installs it; missing, these tests fail (never skip)
from pydicom.dataset import Dataset, FileMetaDataset
from pydicom.uid import CTImageStorage, ExplicitVRLittleEndian, generate_uid

import lfdrr
from conftest import run_cli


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


def write_plan(path, frame, gantry, iso, couch=0.0):
    """An RT Plan of one beam (2, "LAT") written with pydicom."""
    from pydicom.sequence import Sequence
    from pydicom.uid import RTPlanStorage

    meta = FileMetaDataset()
    meta.MediaStorageSOPClassUID = RTPlanStorage
    meta.MediaStorageSOPInstanceUID = generate_uid()
    meta.TransferSyntaxUID = ExplicitVRLittleEndian
    ds = Dataset()
    ds.file_meta = meta
    ds.SOPClassUID = RTPlanStorage
    ds.SOPInstanceUID = meta.MediaStorageSOPInstanceUID
    ds.Modality = "RTPLAN"
    ds.FrameOfReferenceUID = frame
    cp = Dataset()
    cp.ControlPointIndex = 0
    cp.GantryAngle = gantry
    cp.BeamLimitingDeviceAngle = 0
    cp.PatientSupportAngle = couch
    cp.IsocenterPosition = [float(v) for v in iso]
    beam = Dataset()
    beam.BeamNumber = 2
    beam.BeamName = "LAT"
    beam.SourceAxisDistance = 1000
    beam.ControlPointSequence = Sequence([cp])
    ds.BeamSequence = Sequence([beam])
    ds.save_as(path, enforce_file_format=True)


def small_series(directory):
    """An 8 x 6 x 5 CT series (axial, 4 x 3 x 5 mm voxels) with a dense block inside; its frame."""
    directory.mkdir()
    series, frame = generate_uid(), generate_uid()
    for k in range(5):
        stored = np.zeros((6, 8), dtype=np.int16)
        stored[1:5, 2:6] = 500 + 100 * k  # HU = 2 * stored - 1000
        write_slice(directory / f"s{k}.dcm", stored, [-14.0, -7.5, 5.0 * k],
                    [1, 0, 0, 0, 1, 0], series, frame, k + 1)
    # write_slice's PixelSpacing is 0.5 (rows) x 2.0 (columns): a 16 x 3 x 25 mm volume.
    return frame


def test_geometry_from_a_plan_and_the_rt_image_pydicom_reads(tmp_path, cli):
    ct = tmp_path / "ct"
    frame = small_series(ct)
    plan = tmp_path / "plan.dcm"
    iso = (-7.0, -6.75, 10.0)
    write_plan(plan, frame, 90.0, iso)
    g = lfdrr.Geometry.from_plan(plan, "LAT", ct=ct, pixels=32, field_mm=40)
    assert (g.gantry_deg, g.sad_mm, g.isocenter_mm) == (90.0, 1000.0, iso)
    assert lfdrr.Geometry.from_plan(plan, 2).gantry_deg == 90.0
    drr = lfdrr.render(lfdrr.read_ct(ct), [0] * 6, g, method="exact")[0]

    out = tmp_path / "drr.dcm"
    run_cli(cli, "render", "--ct", ct, "--plan", plan, "--beam", "LAT", "--pixels", "32",
        "--field", "40", "--method", "exact", "--out", out)
    ds = pydicom.dcmread(out)
    assert ds.SOPClassUID == pydicom.uid.RTImageStorage
    assert ds.Modality == "RTIMAGE" and ds.RTImagePlane == "NORMAL"
    assert float(ds.GantryAngle) == 90.0
    assert float(ds.RTImageSID) == 1600.0 and float(ds.RadiationMachineSAD) == 1000.0
    assert ds.FrameOfReferenceUID == frame
    assert int(ds.ReferencedBeamNumber) == 2
    assert [float(v) for v in ds.ImagePlanePixelSpacing] == [40 / 32 * 1.6] * 2
    assert [float(v) for v in ds.XRayImageReceptorTranslation] == [0.0, 0.0, -600.0]
    values = ds.pixel_array.astype(np.float64) * float(ds.RescaleSlope) + float(ds.RescaleIntercept)
    slope = float(ds.RescaleSlope)
    assert values.shape == drr.shape
    assert np.abs(values - drr).max() <= slope / 2 + 1e-6 * max(1.0, np.abs(drr).max())
    assert drr.max() > 0.1  # the block is in the beam

    other = tmp_path / "other.dcm"
    write_plan(other, generate_uid(), 90.0, iso)
    with pytest.raises(ValueError, match="FrameOfReferenceUID"):
        lfdrr.Geometry.from_plan(other, "LAT", ct=ct)
    couch = tmp_path / "couch.dcm"
    write_plan(couch, frame, 0.0, iso, couch=45.0)
    with pytest.raises(ValueError, match="PatientSupportAngle 45"):
        lfdrr.Geometry.from_plan(couch, 2)
    with pytest.raises(ValueError, match="BeamName"):
        lfdrr.Geometry.from_plan(plan, "AP")
