//! CT readers: NIfTI-1 (.nii, .nii.gz), MetaImage (.mha, .mhd + .raw, zlib) and DICOM series must
//! agree on dims, spacing, LPS geometry and values for the same volume, and every bad input must
//! come back as an error naming the file and the problem, never a panic. No GPU needed.
//!
//! The NIfTI and MetaImage fixtures are written byte by byte here (not by the crate's writers), so
//! the tests pin the formats, not the crate's own round trip.

mod common;

use std::io::Write;
use std::path::{Path, PathBuf};

use dicom_core::value::PrimitiveValue;
use dicom_core::{DataElement, VR};
use dicom_dictionary_std::tags;
use glam::{DMat3, DMat4, DQuat, DVec3};
use lfdrr::volume::{self, dicom, metaimage, Volume};

/// A fresh, empty scratch directory for one test.
fn scratch(name: &str) -> common::Scratch {
    common::scratch("readers", name)
}

/// 7 x 5 x 4 voxels, anisotropic spacing, a non-trivial origin; values are distinct half-integers
/// (exact in int16 with slope 0.5, within 0.5 HU of DICOM's whole HU).
fn fixture(direction: DMat3) -> Volume {
    let dims = [7, 5, 4];
    let mut hu = Vec::new();
    for k in 0..dims[2] {
        for j in 0..dims[1] {
            for i in 0..dims[0] {
                hu.push(-1000.5 + 97.0 * i as f32 + 211.0 * j as f32 + 503.0 * k as f32);
            }
        }
    }
    Volume::new(
        dims,
        [0.7, 0.8, 2.5],
        DVec3::new(-12.3, 45.6, -78.9),
        direction,
        hu,
        None,
    )
    .unwrap()
}

/// A right-handed oblique orientation whose i axis points roughly to -x (patient right).
fn oblique() -> DMat3 {
    DMat3::from_rotation_x(10f64.to_radians())
        * DMat3::from_rotation_z(20f64.to_radians())
        * DMat3::from_diagonal(DVec3::new(-1.0, -1.0, 1.0))
}

fn assert_same(what: &str, a: &Volume, b: &Volume, hu_tol: f32) {
    assert_eq!(a.dims, b.dims, "{what}: dims");
    for (x, y) in a.spacing_mm.iter().zip(&b.spacing_mm) {
        assert!(
            (x - y).abs() < 1e-4,
            "{what}: spacing {:?} vs {:?}",
            a.spacing_mm,
            b.spacing_mm
        );
    }
    let (ma, mb) = (
        a.world_from_voxel.to_cols_array(),
        b.world_from_voxel.to_cols_array(),
    );
    for (x, y) in ma.iter().zip(&mb) {
        assert!(
            (x - y).abs() < 1e-4,
            "{what}: world_from_voxel\n{:?}\nvs\n{:?}",
            a.world_from_voxel,
            b.world_from_voxel
        );
    }
    let worst =
        a.hu.iter()
            .zip(&b.hu)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f32::max);
    assert!(worst <= hu_tol, "{what}: values differ by up to {worst} HU");
}

/// The error's Display, asserting it mentions every one of `needles`.
fn err_text(r: lfdrr::Result<Volume>, needles: &[&str]) -> String {
    let msg = match r {
        Ok(v) => panic!("expected an error, got a volume of dims {:?}", v.dims),
        Err(e) => e.to_string(),
    };
    eprintln!("refused as expected: {msg}");
    for n in needles {
        assert!(msg.contains(n), "error {msg:?} should mention {n:?}");
    }
    msg
}

// ---------------------------------------------------------------------------------------------
// NIfTI-1 writer for fixtures (little-endian, single file)

#[derive(Clone, Copy)]
enum NiiData {
    F32,
    /// int16 with scl_slope 0.5, scl_inter -1024.
    I16Scaled,
}

struct NiiOpts {
    data: NiiData,
    sform: bool,
    qform: bool,
}

const NII_F32_SFORM: NiiOpts = NiiOpts {
    data: NiiData::F32,
    sform: true,
    qform: false,
};

fn nifti_bytes(vol: &Volume, opts: &NiiOpts) -> Vec<u8> {
    // NIfTI world is RAS: flip x and y of the LPS affine.
    let ras = DMat4::from_diagonal(glam::DVec4::new(-1.0, -1.0, 1.0, 1.0)) * vol.world_from_voxel;
    let mut h = vec![0u8; 348];
    let put = |h: &mut Vec<u8>, at: usize, b: &[u8]| h[at..at + b.len()].copy_from_slice(b);
    put(&mut h, 0, &348i32.to_le_bytes());
    let dim = [
        3i16,
        vol.dims[0] as i16,
        vol.dims[1] as i16,
        vol.dims[2] as i16,
        1,
        1,
        1,
        1,
    ];
    for (n, d) in dim.iter().enumerate() {
        put(&mut h, 40 + 2 * n, &d.to_le_bytes());
    }
    let (datatype, bitpix, slope, inter) = match opts.data {
        NiiData::F32 => (16i16, 32i16, 1.0f32, 0.0f32),
        NiiData::I16Scaled => (4, 16, 0.5, -1024.0),
    };
    put(&mut h, 70, &datatype.to_le_bytes());
    put(&mut h, 72, &bitpix.to_le_bytes());

    // qform: a proper rotation plus qfac = -1 when the grid is left-handed.
    let m3 = DMat3::from_mat4(ras);
    let mut rot = DMat3::from_cols(
        m3.x_axis / vol.spacing_mm[0],
        m3.y_axis / vol.spacing_mm[1],
        m3.z_axis / vol.spacing_mm[2],
    );
    let qfac = if rot.determinant() < 0.0 {
        rot.z_axis = -rot.z_axis;
        -1.0f32
    } else {
        1.0
    };
    let mut q = DQuat::from_mat3(&rot);
    if q.w < 0.0 {
        q = -q;
    }
    let pixdim = [
        qfac,
        vol.spacing_mm[0] as f32,
        vol.spacing_mm[1] as f32,
        vol.spacing_mm[2] as f32,
        0.0,
        0.0,
        0.0,
        0.0,
    ];
    for (n, p) in pixdim.iter().enumerate() {
        put(&mut h, 76 + 4 * n, &p.to_le_bytes());
    }
    put(&mut h, 108, &352.0f32.to_le_bytes());
    put(&mut h, 112, &slope.to_le_bytes());
    put(&mut h, 116, &inter.to_le_bytes());
    h[123] = 2; // xyzt_units: mm
    put(&mut h, 252, &(opts.qform as i16).to_le_bytes());
    put(&mut h, 254, &(opts.sform as i16).to_le_bytes());
    let o = ras.w_axis;
    for (n, v) in [q.x, q.y, q.z, o.x, o.y, o.z].iter().enumerate() {
        put(&mut h, 256 + 4 * n, &(*v as f32).to_le_bytes());
    }
    let rows = ras.transpose();
    for (r, row) in [rows.x_axis, rows.y_axis, rows.z_axis].iter().enumerate() {
        for (c, v) in row.to_array().iter().enumerate() {
            put(&mut h, 280 + 16 * r + 4 * c, &(*v as f32).to_le_bytes());
        }
    }
    put(&mut h, 344, b"n+1\0");
    h.extend_from_slice(&[0; 4]); // no extensions
    for v in &vol.hu {
        match opts.data {
            NiiData::F32 => h.extend_from_slice(&v.to_le_bytes()),
            NiiData::I16Scaled => {
                h.extend_from_slice(&(((v - inter) / slope).round() as i16).to_le_bytes())
            }
        }
    }
    h
}

fn gzip(bytes: &[u8]) -> Vec<u8> {
    let mut e = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
    e.write_all(bytes).unwrap();
    e.finish().unwrap()
}

fn zlib(bytes: &[u8]) -> Vec<u8> {
    let mut e = flate2::write::ZlibEncoder::new(Vec::new(), flate2::Compression::fast());
    e.write_all(bytes).unwrap();
    e.finish().unwrap()
}

fn write(path: &Path, bytes: &[u8]) -> PathBuf {
    std::fs::write(path, bytes).unwrap();
    path.to_path_buf()
}

// ---------------------------------------------------------------------------------------------
// MetaImage header writer for fixtures

/// An ITK-style header: TransformMatrix lists the i, j, k axis directions in turn.
fn mhd_header(vol: &Volume, element_type: &str, msb: bool, extra: &str, data_file: &str) -> String {
    let m = vol.world_from_voxel;
    let s = vol.spacing_mm;
    let a = [
        m.x_axis.truncate() / s[0],
        m.y_axis.truncate() / s[1],
        m.z_axis.truncate() / s[2],
    ];
    let tm: Vec<String> = a
        .iter()
        .flat_map(|v| v.to_array())
        .map(|x| x.to_string())
        .collect();
    let o = m.w_axis;
    format!(
        "ObjectType = Image\nNDims = 3\nBinaryData = True\nBinaryDataByteOrderMSB = {}\n\
         TransformMatrix = {}\nOffset = {} {} {}\nAnatomicalOrientation = RAI\n\
         ElementSpacing = {} {} {}\nDimSize = {} {} {}\nElementType = {element_type}\n{extra}\
         ElementDataFile = {data_file}\n",
        if msb { "True" } else { "False" },
        tm.join(" "),
        o.x,
        o.y,
        o.z,
        s[0],
        s[1],
        s[2],
        vol.dims[0],
        vol.dims[1],
        vol.dims[2],
    )
}

fn f32_le(vol: &Volume) -> Vec<u8> {
    vol.hu.iter().flat_map(|v| v.to_le_bytes()).collect()
}

// ---------------------------------------------------------------------------------------------
// Round trips: every format, read back through `volume::load`

fn all_formats_agree(name: &str, truth: &Volume, dicom_same_grid: bool) {
    let dir = scratch(name);
    let mut read = Vec::new();

    let nii = write(&dir.join("ct.nii"), &nifti_bytes(truth, &NII_F32_SFORM));
    read.push(("nii sform f32", volume::load(&nii).unwrap(), 1e-3));
    let gz = write(
        &dir.join("ct.nii.gz"),
        &gzip(&nifti_bytes(
            truth,
            &NiiOpts {
                data: NiiData::I16Scaled,
                sform: true,
                qform: true,
            },
        )),
    );
    read.push((
        "nii.gz sform int16 scaled",
        volume::load(&gz).unwrap(),
        1e-3,
    ));
    let q = write(
        &dir.join("qform.nii"),
        &nifti_bytes(
            truth,
            &NiiOpts {
                data: NiiData::F32,
                sform: false,
                qform: true,
            },
        ),
    );
    read.push(("nii qform", volume::load(&q).unwrap(), 1e-3));

    let mha = dir.join("ct.mha");
    metaimage::write_mha(&mha, truth).unwrap();
    read.push(("mha (write_mha)", volume::load(&mha).unwrap(), 0.0));

    // .mhd + big-endian double .raw
    let be: Vec<u8> = truth
        .hu
        .iter()
        .flat_map(|v| (*v as f64).to_be_bytes())
        .collect();
    write(&dir.join("ct_be.raw"), &be);
    let mhd = write(
        &dir.join("ct_be.mhd"),
        mhd_header(truth, "MET_DOUBLE", true, "", "ct_be.raw").as_bytes(),
    );
    read.push(("mhd + raw (double, MSB)", volume::load(&mhd).unwrap(), 0.0));

    // .mhd + zlib-compressed .zraw
    let z = zlib(&f32_le(truth));
    write(&dir.join("ct.zraw"), &z);
    let extra = format!("CompressedData = True\nCompressedDataSize = {}\n", z.len());
    let mhdz = write(
        &dir.join("ct_z.mhd"),
        mhd_header(truth, "MET_FLOAT", false, &extra, "ct.zraw").as_bytes(),
    );
    read.push(("mhd + zraw (zlib)", volume::load(&mhdz).unwrap(), 0.0));

    // .mha with LOCAL zlib data
    let mut mhaz = mhd_header(
        truth,
        "MET_FLOAT",
        false,
        "CompressedData = True\n",
        "LOCAL",
    )
    .into_bytes();
    mhaz.extend_from_slice(&z);
    let mhaz = write(&dir.join("ct_z.mha"), &mhaz);
    read.push(("mha LOCAL zlib", volume::load(&mhaz).unwrap(), 0.0));

    let series = dir.join("dicom");
    dicom::write_series(&series, truth).unwrap();
    let dcm = volume::load(&series).unwrap();

    for (what, v, tol) in &read {
        assert_same(what, truth, v, *tol);
        assert!(v.source.is_some(), "{what}: the source path is recorded");
    }
    if dicom_same_grid {
        assert_same("dicom series", truth, &dcm, 0.5);
    } else {
        // A left-handed grid comes back with k reversed (DICOM orders slices along row x column),
        // but every voxel keeps its place in the world and its value.
        assert_eq!(dcm.dims, truth.dims);
        let [nx, ny, nz] = truth.dims;
        for k in 0..nz {
            for j in 0..ny {
                for i in 0..nx {
                    let kd = nz - 1 - k;
                    let p = truth
                        .world_from_voxel
                        .transform_point3(DVec3::new(i as f64, j as f64, k as f64));
                    let pd = dcm
                        .world_from_voxel
                        .transform_point3(DVec3::new(i as f64, j as f64, kd as f64));
                    assert!(
                        (p - pd).length() < 1e-4,
                        "voxel ({i},{j},{k}) moved: {p} vs {pd}"
                    );
                    assert!((truth.at(i, j, k) - dcm.at(i, j, kd)).abs() <= 0.5);
                }
            }
        }
    }
}

#[test]
fn readers_agree_axis_aligned() {
    all_formats_agree("aligned", &fixture(DMat3::IDENTITY), true);
}

#[test]
fn readers_agree_oblique_flipped() {
    let truth = fixture(oblique());
    assert!(
        truth.world_from_voxel.x_axis.x < -0.5,
        "i axis points to -x"
    );
    all_formats_agree("oblique", &truth, true);
}

#[test]
fn readers_agree_left_handed() {
    // Like the chest CT: i along +x, j along -y (anterior), k along +z: det < 0.
    let truth = fixture(DMat3::from_diagonal(DVec3::new(1.0, -1.0, 1.0)));
    all_formats_agree("lefthanded", &truth, false);
}

#[test]
fn nifti_geometry_is_converted_from_ras() {
    // Identity RAS sform with an offset: LPS axes are (-1,0,0), (0,-1,0), (0,0,1).
    let dir = scratch("ras");
    let lps = fixture(DMat3::from_diagonal(DVec3::new(-1.0, -1.0, 1.0)));
    let path = write(&dir.join("ras.nii"), &nifti_bytes(&lps, &NII_F32_SFORM));
    let bytes = std::fs::read(&path).unwrap();
    let srow_x0 = f32::from_le_bytes(bytes[280..284].try_into().unwrap());
    let srow_x3 = f32::from_le_bytes(bytes[292..296].try_into().unwrap());
    assert!(
        (srow_x0 - 0.7).abs() < 1e-6,
        "RAS sform x row starts with +0.7"
    );
    assert!((srow_x3 - 12.3).abs() < 1e-5, "RAS x offset is -(LPS x)");
    let v = volume::load(&path).unwrap();
    assert!((v.world_from_voxel.x_axis.x + 0.7).abs() < 1e-6);
    assert!((v.world_from_voxel.w_axis.x + 12.3).abs() < 1e-5);
    assert!((v.world_from_voxel.w_axis.y - 45.6).abs() < 1e-5);

    // xyzt_units = 1 (metres): millimetres are 1000 times larger.
    let mut metres = bytes.clone();
    metres[123] = 1;
    let m = volume::load(&write(&dir.join("metres.nii"), &metres)).unwrap();
    assert!(
        (m.spacing_mm[2] - 2500.0).abs() < 1e-3,
        "{:?}",
        m.spacing_mm
    );
    assert!((m.world_from_voxel.w_axis.z + 78_900.0).abs() < 0.1);
}

#[test]
fn metaimage_transform_matrix_is_itk_axis_order() {
    // A 90-degree rotation about z: i -> +y, j -> -x. ITK writes "0 1 0 -1 0 0 0 0 1".
    let dir = scratch("itkaxes");
    let v = fixture(DMat3::from_cols(
        DVec3::Y,
        DVec3::new(-1.0, 0.0, 0.0),
        DVec3::Z,
    ));
    let header = mhd_header(&v, "MET_FLOAT", false, "", "LOCAL");
    assert!(
        header.contains("TransformMatrix = 0 1 0 -1 0 0 0 0 1"),
        "{header}"
    );
    let mut bytes = header.into_bytes();
    bytes.extend_from_slice(&f32_le(&v));
    let got = volume::load(&write(&dir.join("rot.mha"), &bytes)).unwrap();
    assert_same("rotated mha", &v, &got, 0.0);
}

#[test]
fn write_mha_is_atomic_and_overwrites() {
    let dir = scratch("atomic");
    let path = dir.join("a.mha");
    let v = fixture(oblique());
    metaimage::write_mha(&path, &v).unwrap();
    metaimage::write_mha(&path, &v).unwrap();
    let names: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(names.len(), 1, "no temporary left behind: {names:?}");
    assert_same("rewritten", &v, &volume::load(&path).unwrap(), 0.0);
}

// ---------------------------------------------------------------------------------------------
// Bad NIfTI

#[test]
fn nifti_bad_inputs_are_errors() {
    let dir = scratch("badnii");
    let v = fixture(DMat3::IDENTITY);
    let good = nifti_bytes(&v, &NII_F32_SFORM);
    let case = |name: &str, bytes: &[u8], needles: &[&str]| {
        let p = write(&dir.join(name), bytes);
        let mut all = vec![name];
        all.extend_from_slice(needles);
        err_text(volume::load(&p), &all)
    };

    case("short_data.nii", &good[..good.len() - 10], &["truncated"]);
    case("short_header.nii", &good[..200], &["truncated", "header"]);
    case("empty.nii", &[], &["truncated"]);
    let mut gz = gzip(&good);
    gz.truncate(gz.len() / 2);
    case("cut.nii.gz", &gz, &[]);

    let mut b = good.clone();
    b[344..348].copy_from_slice(b"xyz\0");
    case("magic.nii", &b, &["magic"]);

    let mut b = good.clone();
    b[44..46].copy_from_slice(&0i16.to_le_bytes());
    case("zero_dim.nii", &b, &["dim[2] = 0"]);

    let mut b = good.clone();
    b[42..44].copy_from_slice(&(-7i16).to_le_bytes());
    case("negative_dim.nii", &b, &["dim[1] = -7"]);

    let mut b = good.clone();
    b[40..42].copy_from_slice(&4i16.to_le_bytes());
    b[48..50].copy_from_slice(&3i16.to_le_bytes());
    case("four_d.nii", &b, &["dim[4] = 3"]);

    // Without an sform, pixdim is the spacing: 0 is refused.
    let mut b = nifti_bytes(
        &v,
        &NiiOpts {
            data: NiiData::F32,
            sform: false,
            qform: true,
        },
    );
    b[80..84].copy_from_slice(&0.0f32.to_le_bytes());
    case("zero_pixdim.nii", &b, &["pixdim[1]"]);

    // A non-finite scaling would make every voxel NaN (or silently unscaled).
    let mut b = good.clone();
    b[112..116].copy_from_slice(&f32::NAN.to_le_bytes());
    case("nan_slope.nii", &b, &["scl_slope = NaN", "finite"]);
    let mut b = good.clone();
    b[116..120].copy_from_slice(&f32::INFINITY.to_le_bytes());
    case("inf_inter.nii", &b, &["scl_inter = inf", "finite"]);

    // A gzip member whose trailer does not match its data: the CRC32, then the length.
    for (name, from_end) in [("crc.nii.gz", 8), ("isize.nii.gz", 4)] {
        let mut gz = gzip(&good);
        let at = gz.len() - from_end;
        gz[at] ^= 0x5a;
        case(name, &gz, &["corrupt or truncated gzip data"]);
    }

    let mut b = nifti_bytes(
        &v,
        &NiiOpts {
            data: NiiData::F32,
            sform: false,
            qform: true,
        },
    );
    b[84..88].copy_from_slice(&f32::NAN.to_le_bytes());
    case("nan_pixdim.nii", &b, &["pixdim[2]", "NaN"]);

    let mut b = good.clone();
    b[84..88].copy_from_slice(&1.6f32.to_le_bytes());
    case("pixdim_vs_sform.nii", &b, &["pixdim[2]", "sform"]);

    // qform geometry with a negative pixdim
    let mut b = nifti_bytes(
        &v,
        &NiiOpts {
            data: NiiData::F32,
            sform: false,
            qform: true,
        },
    );
    b[88..92].copy_from_slice(&(-2.5f32).to_le_bytes());
    case("negative_pixdim.nii", &b, &["pixdim[3]", "negative"]);

    // A sheared sform (gantry-tilt style) is refused.
    let mut b = good.clone();
    b[316..320].copy_from_slice(&0.3f32.to_le_bytes()); // srow_z[1]
    case("shear.nii", &b, &["perpendicular"]);

    let mut b = good.clone();
    b[70..72].copy_from_slice(&32i16.to_le_bytes()); // complex64
    case("complex.nii", &b, &["datatype 32"]);

    let mut b = good.clone();
    b[72..74].copy_from_slice(&16i16.to_le_bytes());
    case("bitpix.nii", &b, &["bitpix"]);

    let mut b = good.clone();
    b[108..112].copy_from_slice(&100.0f32.to_le_bytes());
    case("vox_offset.nii", &b, &["vox_offset"]);

    let mut b = good.clone();
    b[0..4].copy_from_slice(&540i32.to_le_bytes());
    case("nifti2.nii", &b, &["NIfTI-2"]);

    // NaN voxel in float data
    let mut b = good.clone();
    let at = 352 + 4 * 17;
    b[at..at + 4].copy_from_slice(&f32::NAN.to_le_bytes());
    case("nan_voxel.nii", &b, &["NaN"]);
    let p = write(&dir.join("nan_voxel.nii.gz"), &gzip(&b));
    err_text(volume::load(&p), &["nan_voxel.nii.gz", "NaN"]);

    err_text(volume::load(&dir.join("absent.nii")), &["absent.nii"]);
}

#[test]
fn nifti_with_zero_pixdim_takes_the_sform_spacing() {
    let dir = scratch("pixdim0");
    let v = fixture(DMat3::IDENTITY);
    let mut b = nifti_bytes(&v, &NII_F32_SFORM);
    b[80..84].copy_from_slice(&0.0f32.to_le_bytes());
    b[84..88].copy_from_slice(&0.0f32.to_le_bytes());
    let p = write(&dir.join("pixdim0.nii"), &b);
    let read = volume::load(&p).unwrap();
    assert_same("pixdim 0 and NaN, sform", &v, &read, 0.0);
}

#[test]
fn nifti_never_panics_on_cut_or_corrupt_files() {
    let dir = scratch("fuzznii");
    let good = nifti_bytes(&fixture(oblique()), &NII_F32_SFORM);
    let p = dir.join("f.nii");
    for len in 0..good.len() {
        std::fs::write(&p, &good[..len]).unwrap();
        assert!(volume::load(&p).is_err(), "cut at {len} must be an error");
    }
    // Every header byte replaced by a few patterns: whatever happens, no panic.
    for at in 0..352 {
        for x in [0x00u8, 0xff, 0x80, 0x7f] {
            let mut b = good.clone();
            b[at] = x;
            std::fs::write(&p, &b).unwrap();
            let _ = volume::load(&p);
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Bad MetaImage

#[test]
fn metaimage_bad_inputs_are_errors() {
    let dir = scratch("badmha");
    let v = fixture(DMat3::IDENTITY);
    let data = f32_le(&v);
    let mha = |header: String| {
        let mut b = header.into_bytes();
        b.extend_from_slice(&data);
        b
    };
    let good = mhd_header(&v, "MET_FLOAT", false, "", "LOCAL");
    let case = |name: &str, bytes: &[u8], needles: &[&str]| {
        let p = write(&dir.join(name), bytes);
        let mut all = vec![name];
        all.extend_from_slice(needles);
        err_text(volume::load(&p), &all)
    };

    let full = mha(good.clone());
    case("short.mha", &full[..full.len() - 3], &["truncated"]);
    let cut = good.split("ElementType").next().unwrap();
    case("no_data_file.mha", cut.as_bytes(), &["ElementDataFile"]);
    case("empty.mha", &[], &["not a MetaImage"]);
    case(
        "binary.mha",
        &[0xde, 0xad, 0xbe, 0xef, 0x00, 0x01, b'\n', 0x02],
        &["not"],
    );
    case(
        "garbage.mha",
        b"hello world\nthis is not a header\n",
        &["Key = Value"],
    );

    for (name, spacing, needle) in [
        ("zero_spacing.mha", "0.7 0 2.5", "spacing along axis 1 is 0"),
        (
            "negative_spacing.mha",
            "0.7 0.8 -2.5",
            "spacing along axis 2 is -2.5",
        ),
        ("nan_spacing.mha", "nan 0.8 2.5", "NaN"),
    ] {
        let h = good.replace(
            "ElementSpacing = 0.7 0.8 2.5",
            &format!("ElementSpacing = {spacing}"),
        );
        assert_ne!(h, good);
        case(name, &mha(h), &[needle]);
    }
    case(
        "zero_dim.mha",
        &mha(good.replace("DimSize = 7 5 4", "DimSize = 7 0 4")),
        &["DimSize"],
    );
    case(
        "ndims.mha",
        &mha(good.replace("NDims = 3", "NDims = 2")),
        &["NDims"],
    );
    case(
        "bad_type.mha",
        &mha(good.replace("MET_FLOAT", "MET_FLOAT_ARRAY")),
        &["ElementType"],
    );
    case(
        "ascii.mha",
        &mha(good.replace("BinaryData = True", "BinaryData = False")),
        &["ASCII"],
    );
    case(
        "bad_number.mha",
        &mha(good.replace("Offset = -12.3", "Offset = twelve")),
        &["Offset", "3 numbers"],
    );
    case(
        "shear.mha",
        &mha(good.replace(
            "TransformMatrix = 1 0 0 0 1 0",
            "TransformMatrix = 1 0 0 0.5 1 0",
        )),
        &["perpendicular"],
    );

    let mut nan = full.clone();
    let n = nan.len();
    nan[n - 4..].copy_from_slice(&f32::NAN.to_le_bytes());
    case("nan_voxel.mha", &nan, &["NaN"]);

    let mut z = mhd_header(&v, "MET_FLOAT", false, "CompressedData = True\n", "LOCAL").into_bytes();
    let zdata = zlib(&data);
    z.extend_from_slice(&zdata[..zdata.len() / 2]);
    case("cut_zlib.mha", &z, &[]);
    let mut z = mhd_header(&v, "MET_FLOAT", false, "CompressedData = True\n", "LOCAL").into_bytes();
    z.extend_from_slice(&data);
    case("not_zlib.mha", &z, &["zlib"]);
    // zlib's Adler-32 trailer of other data.
    let mut z = mhd_header(&v, "MET_FLOAT", false, "CompressedData = True\n", "LOCAL").into_bytes();
    let mut zdata = zlib(&data);
    let last = zdata.len() - 1;
    zdata[last] ^= 0x5a;
    z.extend_from_slice(&zdata);
    case("adler.mha", &z, &["corrupt or truncated zlib"]);

    let h = mhd_header(&v, "MET_FLOAT", false, "", "missing.raw");
    case("missing_raw.mhd", h.as_bytes(), &["missing.raw"]);
    write(&dir.join("short.raw"), &data[..data.len() - 8]);
    let h = mhd_header(&v, "MET_FLOAT", false, "", "short.raw");
    case("short_raw.mhd", h.as_bytes(), &["short.raw", "truncated"]);
    let h = mhd_header(&v, "MET_FLOAT", false, "", "slice%03d.raw 1 4 1");
    case("pattern.mhd", h.as_bytes(), &["ElementDataFile"]);
}

#[test]
fn metaimage_header_size_is_skipped() {
    let dir = scratch("hdrsize");
    let v = fixture(oblique());
    let mut raw = vec![0xabu8; 100];
    raw.extend_from_slice(&f32_le(&v));
    write(&dir.join("pad.raw"), &raw);
    let h = mhd_header(&v, "MET_FLOAT", false, "HeaderSize = 100\n", "pad.raw");
    let got = volume::load(&write(&dir.join("pad.mhd"), h.as_bytes())).unwrap();
    assert_same("HeaderSize 100", &v, &got, 0.0);
    let h = mhd_header(&v, "MET_FLOAT", false, "HeaderSize = -1\n", "pad.raw");
    let got = volume::load(&write(&dir.join("tail.mhd"), h.as_bytes())).unwrap();
    assert_same("HeaderSize -1", &v, &got, 0.0);
}

#[test]
fn metaimage_never_panics_on_cut_files() {
    let dir = scratch("fuzzmha");
    let p = dir.join("f.mha");
    metaimage::write_mha(&p, &fixture(oblique())).unwrap();
    let good = std::fs::read(&p).unwrap();
    for len in 0..good.len() {
        std::fs::write(&p, &good[..len]).unwrap();
        assert!(volume::load(&p).is_err(), "cut at {len} must be an error");
    }
}

// ---------------------------------------------------------------------------------------------
// Bad DICOM series

fn series(name: &str, v: &Volume) -> common::Scratch {
    let dir = scratch(name);
    dicom::write_series(&dir, v).unwrap();
    dir
}

fn slice_path(dir: &Path, k: usize) -> PathBuf {
    dir.join(format!("slice_{k:04}.dcm"))
}

/// Rewrites one slice file with `edit` applied to its data set.
fn edit_slice(path: &Path, edit: impl FnOnce(&mut dicom_object::DefaultDicomObject)) {
    let mut obj = dicom_object::open_file(path).unwrap();
    edit(&mut obj);
    obj.write_to_file(path).unwrap();
}

fn set_ipp(obj: &mut dicom_object::DefaultDicomObject, p: DVec3) {
    let strs = [p.x, p.y, p.z].map(|v| format!("{v:.6}"));
    obj.put(DataElement::new(
        tags::IMAGE_POSITION_PATIENT,
        VR::DS,
        PrimitiveValue::Strs(strs.into_iter().collect()),
    ));
}

#[test]
fn dicom_bad_series_are_errors() {
    let v = fixture(DMat3::IDENTITY);

    // Two series in one directory.
    let dir = series("mixed", &v);
    let other = scratch("mixed_other");
    dicom::write_series(&other, &v).unwrap();
    std::fs::copy(slice_path(&other, 0), dir.join("other_0.dcm")).unwrap();
    let msg = err_text(
        volume::load(&dir),
        &["mixed series", "2 SeriesInstanceUIDs"],
    );
    assert!(msg.contains("2.25."), "lists the UIDs: {msg}");

    // Gantry tilt: each slice shifted 0.4 mm along y per slice.
    let dir = series("tilt", &v);
    for k in 0..4 {
        let p = v
            .world_from_voxel
            .transform_point3(DVec3::new(0.0, 0.0, k as f64));
        edit_slice(&slice_path(&dir, k), |o| {
            set_ipp(o, p + DVec3::new(0.0, 0.4 * k as f64, 0.0))
        });
    }
    err_text(volume::load(&dir), &["gantry tilt", "slice_0001.dcm"]);

    // A missing slice makes the spacing non-uniform.
    let dir = series("gap", &v);
    std::fs::remove_file(slice_path(&dir, 1)).unwrap();
    err_text(volume::load(&dir), &["non-uniform slice spacing"]);

    // The same slice twice.
    let dir = series("dup", &v);
    std::fs::copy(slice_path(&dir, 2), dir.join("copy_of_2.dcm")).unwrap();
    err_text(volume::load(&dir), &["duplicate slice position"]);

    // One slice with another orientation.
    let dir = series("iop", &v);
    edit_slice(&slice_path(&dir, 3), |o| {
        o.put(DataElement::new(
            tags::IMAGE_ORIENTATION_PATIENT,
            VR::DS,
            PrimitiveValue::Strs(
                ["0", "1", "0", "1", "0", "0"]
                    .map(String::from)
                    .into_iter()
                    .collect(),
            ),
        ));
    });
    err_text(
        volume::load(&dir),
        &["ImageOrientationPatient", "slice_0003.dcm"],
    );

    // One slice with another pixel spacing.
    let dir = series("ps", &v);
    edit_slice(&slice_path(&dir, 0), |o| {
        o.put(DataElement::new(
            tags::PIXEL_SPACING,
            VR::DS,
            PrimitiveValue::Strs(["0.9", "0.7"].map(String::from).into_iter().collect()),
        ));
    });
    err_text(volume::load(&dir), &["PixelSpacing"]);

    // A compressed transfer syntax is named and refused.
    let dir = series("jpeg", &v);
    edit_slice(&slice_path(&dir, 0), |o| {
        o.meta_mut().transfer_syntax = "1.2.840.10008.1.2.4.70".to_string();
        o.meta_mut().update_information_group_length();
    });
    err_text(
        volume::load(&dir),
        &["1.2.840.10008.1.2.4.70", "JPEG Lossless"],
    );

    // Truncated pixel data.
    let dir = series("shortpix", &v);
    edit_slice(&slice_path(&dir, 0), |o| {
        o.put(DataElement::new(
            tags::PIXEL_DATA,
            VR::OW,
            PrimitiveValue::from(vec![0u8; 20]),
        ));
    });
    err_text(
        volume::load(&dir),
        &["truncated pixel data", "slice_0000.dcm"],
    );

    // No DICOM at all.
    let dir = scratch("nodicom");
    write(&dir.join("README.txt"), b"not a DICOM file");
    err_text(volume::load(&dir), &["no DICOM image", "README.txt"]);
    let dir = scratch("emptydir");
    err_text(volume::load(&dir), &["no DICOM image"]);

    for name in [
        "mixed",
        "mixed_other",
        "tilt",
        "gap",
        "dup",
        "iop",
        "ps",
        "jpeg",
        "shortpix",
        "nodicom",
        "emptydir",
    ] {
        let _ = std::fs::remove_dir_all(scratch(name));
    }
}

#[test]
fn dicom_skips_junk_and_cut_files_without_panicking() {
    let v = fixture(oblique());
    let dir = series("junk", &v);
    write(&dir.join("notes.txt"), b"hello");
    write(&dir.join("DICOMDIR-less-junk"), &[0u8; 300]);
    assert_same("series with junk", &v, &volume::load(&dir).unwrap(), 0.5);

    // Cut one slice at many lengths: an error or a skipped file, never a panic.
    let good = std::fs::read(slice_path(&dir, 3)).unwrap();
    for len in (0..good.len()).step_by(37) {
        std::fs::write(slice_path(&dir, 3), &good[..len]).unwrap();
        if let Ok(got) = volume::load(&dir) {
            // Only possible when the cut file was skipped entirely: 3 slices remain.
            assert_eq!(got.dims[2], 3, "cut at {len}");
        }
    }
}

#[test]
fn dicom_rescale_slope_0_is_refused_by_name() {
    let v = fixture(DMat3::IDENTITY);
    let dir = series("slope0", &v);
    edit_slice(&slice_path(&dir, 2), |o| {
        o.put(DataElement::new(
            tags::RESCALE_SLOPE,
            VR::DS,
            PrimitiveValue::from("0"),
        ));
    });
    err_text(
        volume::load(&dir),
        &["slice_0002.dcm", "RescaleSlope 0", "non-zero slope"],
    );
}

#[test]
fn dicom_rescale_and_sign_are_applied() {
    // Values needing a shifted intercept (> 32767 - 1024) still round-trip within 0.5 HU.
    let mut v = fixture(DMat3::IDENTITY);
    for (n, x) in v.hu.iter_mut().enumerate() {
        *x = if n % 2 == 0 {
            32_000.0
        } else {
            -3000.0 + n as f32
        };
    }
    let dir = series("rescale", &v);
    let obj = dicom_object::open_file(slice_path(&dir, 0)).unwrap();
    let intercept = obj
        .element(tags::RESCALE_INTERCEPT)
        .unwrap()
        .to_float64()
        .unwrap();
    assert_ne!(intercept, -1024.0, "the range forced another intercept");
    assert_same("rescaled", &v, &volume::load(&dir).unwrap(), 0.5);
}

#[test]
fn dicom_unsigned_12_bit_reads_the_same() {
    // The writer stores HU + 1024 (all positive here): reinterpreting the samples as unsigned
    // 12-bit must not change any value.
    let v = fixture(oblique());
    let dir = series("u12", &v);
    for k in 0..4 {
        edit_slice(&slice_path(&dir, k), |o| {
            for (tag, value) in [
                (tags::PIXEL_REPRESENTATION, 0u16),
                (tags::BITS_STORED, 12),
                (tags::HIGH_BIT, 11),
            ] {
                o.put(DataElement::new(tag, VR::US, PrimitiveValue::from(value)));
            }
        });
    }
    assert_same("unsigned 12-bit", &v, &volume::load(&dir).unwrap(), 0.5);
}

// ---------------------------------------------------------------------------------------------
// The real chest CT (../shared/data, present in CI)

#[test]
fn chest_ct_nifti_reads() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/chest_ct.nii.gz");
    if !path.exists() {
        // A fresh checkout has no ../shared: there the test says so and passes. CI sets
        // LFDRR_REQUIRE_SHARED_DATA=1 (.ci/run), where an absent file is a failure.
        assert!(
            std::env::var("LFDRR_REQUIRE_SHARED_DATA").map_or(true, |v| v != "1"),
            "{} is absent and LFDRR_REQUIRE_SHARED_DATA=1: the chest-CT test cannot run",
            path.display()
        );
        eprintln!(
            "\n\n*** SKIPPED chest_ct_nifti_reads: {} is absent (set \
             LFDRR_REQUIRE_SHARED_DATA=1 to make that a failure) ***\n\n",
            path.display()
        );
        return;
    }
    let t = std::time::Instant::now();
    let v = volume::load(&path).unwrap();
    let secs = t.elapsed().as_secs_f64();
    assert_eq!(v.dims, [512, 512, 133]);
    for (s, want) in v.spacing_mm.iter().zip([0.703125, 0.703125, 2.5]) {
        assert!((s - want).abs() < 1e-6, "spacing {:?}", v.spacing_mm);
    }
    let (lo, hi) =
        v.hu.iter()
            .fold((f32::MAX, f32::MIN), |(lo, hi), &x| (lo.min(x), hi.max(x)));
    assert!((-2049.0..=-1023.0).contains(&lo), "HU min {lo}");
    assert!(hi > 1000.0, "HU max {hi}");
    // RAS sform diag(-0.703125, 0.703125, 2.5) at (166, -187.6, -340) in LPS:
    let m = v.world_from_voxel;
    let want = DMat4::from_cols_array(&[
        0.703125,
        0.0,
        0.0,
        0.0, //
        0.0,
        -0.703125,
        0.0,
        0.0, //
        0.0,
        0.0,
        2.5,
        0.0, //
        -166.0,
        187.596_878_051_757_8,
        -340.0,
        1.0,
    ]);
    for (a, b) in m.to_cols_array().iter().zip(want.to_cols_array()) {
        assert!((a - b).abs() < 1e-4, "world_from_voxel {m:?}");
    }
    eprintln!("chest CT read in {secs:.2} s; HU [{lo}, {hi}]; world_from_voxel = {m:?}");
}

/// The offset of the first occurrence of `pattern` in `bytes`.
fn find_bytes(bytes: &[u8], pattern: &[u8]) -> usize {
    bytes
        .windows(pattern.len())
        .position(|w| w == pattern)
        .unwrap_or_else(|| panic!("{pattern:?} not found"))
}

/// An element claiming more bytes than its file holds (here the last slice's PixelData claims
/// 4 GiB) is refused naming the file and the element, before the DICOM parser allocates the
/// claimed length; left to the parser, it would be allocated, fail to read, and the slice be
/// skipped as "not DICOM": a series one slice short.
#[test]
fn dicom_element_longer_than_its_file_is_refused_before_allocating() {
    let v = fixture(oblique());
    let dir = series("hugelen", &v);
    let last = slice_path(&dir, v.dims[2] - 1);
    let mut b = std::fs::read(&last).unwrap();
    // (7FE0,0010) OW, 2 reserved bytes, then the 32-bit length.
    let at = find_bytes(&b, &[0xE0, 0x7F, 0x10, 0x00, b'O', b'W']) + 8;
    b[at..at + 4].copy_from_slice(&0xFFFF_FFF0u32.to_le_bytes());
    write(&last, &b);
    err_text(
        volume::load(&dir),
        &[
            "slice_0003.dcm",
            "(7FE0,0010)",
            "4294967280 bytes",
            "corrupt DICOM",
        ],
    );
}

/// A numeric element whose length is not a whole number of values (an InstanceNumber
/// re-labelled FD, 2 bytes long) is refused by name; left to the parser, it would read no value
/// from it but count its 2 bytes as read, take the next header 2 bytes off and allocate the
/// "length" it found there (825 MB), then skip the slice as "not DICOM".
#[test]
fn dicom_numeric_element_of_a_partial_value_is_refused() {
    let v = fixture(oblique());
    let dir = series("fdlen", &v);
    let last = slice_path(&dir, v.dims[2] - 1);
    let mut b = std::fs::read(&last).unwrap();
    // (0020,0013) IS "4 " -> FD
    let at = find_bytes(&b, &[0x20, 0x00, 0x13, 0x00, b'I', b'S']) + 4;
    b[at..at + 2].copy_from_slice(b"FD");
    write(&last, &b);
    err_text(
        volume::load(&dir),
        &[
            "slice_0003.dcm",
            "(0020,0013)",
            "FD",
            "not a whole number of 8-byte values",
        ],
    );
}

/// An `ElementDataFile` that is not a regular file (`/dev/zero`) is refused by name; read as
/// one, it would yield voxels for as long as DimSize claims (800 MB of zeros here, returned as
/// a volume; a larger DimSize grows the buffer until memory runs out).
#[test]
fn metaimage_data_file_must_be_a_regular_file() {
    let dir = scratch("devzero");
    let h = "ObjectType = Image\nNDims = 3\nDimSize = 1000 1000 100\nElementType = MET_DOUBLE\n\
             ElementDataFile = /dev/zero\n";
    let t = std::time::Instant::now();
    err_text(
        metaimage::read(&write(&dir.join("zero.mhd"), h.as_bytes())),
        &["ElementDataFile", "/dev/zero", "not a regular file"],
    );
    assert!(t.elapsed().as_secs_f64() < 5.0);
}
