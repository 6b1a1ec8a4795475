//! NIfTI-1 reader: single-file `.nii` and gzip-compressed `.nii.gz`.
//!
//! The 348-byte header is parsed by the `nifti` crate (byte order detection, field layout); the
//! voxel data are read here, after the header has been checked against the file, because the
//! crate's volume path allocates from header dims before any check and `expect`s on odd input.
//!
//! Geometry follows the NIfTI-1 standard (`nifti1.h`): the sform when `sform_code > 0`, else the
//! quaternion qform when `qform_code > 0`, else pixdim alone (ANALYZE "method 1"). NIfTI world is
//! RAS; it is converted to LPS by negating the x and y rows of the affine. Spatial units (metres,
//! micrometres) are converted to millimetres. Voxels become HU through `scl_slope`/`scl_inter`
//! (slope 0 or non-finite means no scaling, as in the standard and nibabel).

use std::fs::File;
use std::io::{self, BufRead, BufReader, Read};
use std::path::Path;

use flate2::bufread::MultiGzDecoder;
use glam::{DMat3, DVec3};
use nifti::{Endianness, NiftiHeader};

use super::metaimage::{check_to_end, decode, read_exact_bounded, stream_error, unit_axes, Sample};
use super::Volume;
use crate::error::{Error, Result};

/// Size of the NIfTI-1 header; the voxels (`n+1` files) start at `vox_offset >= 352`.
const HEADER_BYTES: usize = 348;

/// Relative disagreement tolerated between an sform column's length and |pixdim| (float32 headers
/// written by different tools differ in the last digits; anything larger is a contradiction).
const PIXDIM_TOLERANCE: f64 = 1e-3;

/// Reads a NIfTI-1 CT (`.nii` or `.nii.gz`); voxel values (after scl_slope/scl_inter) are HU.
pub fn read(path: &Path) -> Result<Volume> {
    let file = File::open(path).map_err(|e| Error::io(path, e))?;
    let mut buffered = BufReader::new(file);
    // Trust the gzip magic, not the extension: misnamed files are common.
    let is_gz = buffered
        .fill_buf()
        .map_err(|e| Error::io(path, e))?
        .starts_with(&[0x1f, 0x8b]);
    let mut reader: Box<dyn Read> = if is_gz {
        Box::new(MultiGzDecoder::new(buffered))
    } else {
        Box::new(buffered)
    };
    let what = if is_gz { "gzip data" } else { "NIfTI data" };

    let mut raw = [0u8; HEADER_BYTES];
    reader.read_exact(&mut raw).map_err(|e| match e.kind() {
        io::ErrorKind::UnexpectedEof => Error::format(
            path,
            format!("truncated: shorter than the {HEADER_BYTES}-byte NIfTI-1 header"),
        ),
        _ => stream_error(path, what, e),
    })?;
    let header = parse_header(path, &raw)?;
    let layout = Layout::check(path, &header)?;

    // Skip the extensions between the header and vox_offset.
    let skip = layout.vox_offset - HEADER_BYTES;
    read_exact_bounded(path, &mut reader, skip, "header extensions")?;
    let data_what = if is_gz {
        "voxel data (gzip)"
    } else {
        "voxel data"
    };
    let bytes = read_exact_bounded(path, &mut reader, layout.nbytes, data_what)?;
    if is_gz {
        check_to_end(path, &mut reader, "gzip data")?;
    }
    drop(reader);

    let (slope, inter) = scaling(path, &header)?;
    let big_endian = header.endianness == Endianness::Big;
    let hu = decode(&bytes, layout.sample, big_endian, slope, inter);
    drop(bytes);

    let (spacing, origin, direction) = geometry(path, &header)?;
    Volume::new(
        layout.dims,
        spacing,
        origin,
        direction,
        hu,
        Some(path.to_path_buf()),
    )
}

/// Parses the header bytes, naming the usual reasons a file is not NIfTI-1.
fn parse_header(path: &Path, raw: &[u8; HEADER_BYTES]) -> Result<NiftiHeader> {
    let sizeof_hdr = [
        i32::from_le_bytes([raw[0], raw[1], raw[2], raw[3]]),
        i32::from_be_bytes([raw[0], raw[1], raw[2], raw[3]]),
    ];
    if sizeof_hdr.contains(&540) {
        return Err(Error::format(
            path,
            "NIfTI-2 files are not supported (convert to NIfTI-1)",
        ));
    }
    let header = NiftiHeader::from_reader(&raw[..]).map_err(|e| match e {
        nifti::NiftiError::InvalidFormat => Error::format(
            path,
            format!(
                "not a NIfTI-1 file: wrong magic {:?} (expected \"n+1\")",
                String::from_utf8_lossy(&raw[344..348])
            ),
        ),
        e => Error::format(path, format!("bad NIfTI-1 header: {e}")),
    })?;
    if header.sizeof_hdr != HEADER_BYTES as i32 {
        return Err(Error::format(
            path,
            format!(
                "sizeof_hdr is {} (expected {HEADER_BYTES}): not a NIfTI-1 file",
                header.sizeof_hdr
            ),
        ));
    }
    if &header.magic == nifti::header::MAGIC_CODE_NI1 {
        return Err(Error::format(
            path,
            "magic \"ni1\" is a header-only .hdr/.img pair; only single-file .nii/.nii.gz is \
             supported",
        ));
    }
    Ok(header)
}

/// What the header says about the voxel block, checked for consistency.
struct Layout {
    dims: [usize; 3],
    sample: Sample,
    vox_offset: usize,
    nbytes: usize,
}

impl Layout {
    fn check(path: &Path, h: &NiftiHeader) -> Result<Self> {
        // dim[] is signed in the standard; the crate stores it as u16.
        let dim: Vec<i64> = h.dim.iter().map(|&d| d as i16 as i64).collect();
        let ndim = dim[0];
        if !(3..=7).contains(&ndim) {
            return Err(Error::format(
                path,
                format!("dim[0] = {ndim}: a CT needs 3 (or up to 7 with extra dimensions of 1)"),
            ));
        }
        for (a, &d) in dim.iter().enumerate().take(4).skip(1) {
            if d <= 0 {
                return Err(Error::format(
                    path,
                    format!("dim[{a}] = {d}: every dimension must be positive"),
                ));
            }
        }
        for (a, &d) in dim.iter().enumerate().take(ndim as usize + 1).skip(4) {
            if d != 1 {
                return Err(Error::format(
                    path,
                    format!("dim[{a}] = {d}: a 4-D or larger image is not a single CT volume"),
                ));
            }
        }
        let dims = [dim[1] as usize, dim[2] as usize, dim[3] as usize];

        let (sample, name) = match h.datatype {
            2 => (Sample::U8, "uint8"),
            4 => (Sample::I16, "int16"),
            8 => (Sample::I32, "int32"),
            16 => (Sample::F32, "float32"),
            64 => (Sample::F64, "float64"),
            256 => (Sample::I8, "int8"),
            512 => (Sample::U16, "uint16"),
            768 => (Sample::U32, "uint32"),
            1024 => (Sample::I64, "int64"),
            1280 => (Sample::U64, "uint64"),
            t => {
                return Err(Error::format(
                    path,
                    format!(
                        "datatype {t} is not a supported scalar type (complex, RGB and float128 \
                         are not CT data)"
                    ),
                ))
            }
        };
        if h.bitpix as usize != sample.size() * 8 {
            return Err(Error::format(
                path,
                format!(
                    "bitpix = {} contradicts datatype {name} ({} bits)",
                    h.bitpix,
                    sample.size() * 8
                ),
            ));
        }
        let off = h.vox_offset;
        if !off.is_finite() || off < 352.0 || off.fract() != 0.0 || off > 1e9 {
            return Err(Error::format(
                path,
                format!("vox_offset = {off}: must be a whole number >= 352"),
            ));
        }
        let nbytes = dims[0]
            .checked_mul(dims[1])
            .and_then(|v| v.checked_mul(dims[2]))
            .and_then(|v| v.checked_mul(sample.size()))
            .ok_or_else(|| Error::format(path, format!("dims {dims:?} overflow")))?;
        Ok(Layout {
            dims,
            sample,
            vox_offset: off as usize,
            nbytes,
        })
    }
}

/// `(slope, inter)` to apply; slope 0 means "not scaled" (nifti1.h). A non-finite slope, or a
/// non-finite intercept of a scaled image, is refused: either would make every voxel NaN or
/// infinite, or silently unscaled.
fn scaling(path: &Path, h: &NiftiHeader) -> Result<(f64, f64)> {
    let (slope, inter) = (h.scl_slope as f64, h.scl_inter as f64);
    if !slope.is_finite() {
        return Err(Error::format(
            path,
            format!("scl_slope = {slope}: the voxel scaling must be finite"),
        ));
    }
    if slope == 0.0 {
        return Ok((1.0, 0.0));
    }
    if !inter.is_finite() {
        return Err(Error::format(
            path,
            format!("scl_inter = {inter}: the voxel scaling must be finite"),
        ));
    }
    Ok((slope, inter))
}

/// Millimetres per unit of `xyzt_units`' spatial code (unknown is taken as mm).
fn unit_mm(h: &NiftiHeader) -> f64 {
    match h.xyzt_units & 0x07 {
        1 => 1000.0, // metre
        3 => 1e-3,   // micrometre
        _ => 1.0,    // mm or unknown
    }
}

/// A header's geometry: `(spacing mm, origin LPS mm, direction columns in LPS)`.
type Geometry = ([f64; 3], DVec3, DMat3);

/// The geometry from the header.
fn geometry(path: &Path, h: &NiftiHeader) -> Result<Geometry> {
    let unit = unit_mm(h);
    let pixdim: [f64; 3] = std::array::from_fn(|a| h.pixdim[a + 1] as f64 * unit);
    // With an sform, its columns give the spacing (pixdim is checked against them when set);
    // without one, pixdim is the spacing.
    if h.sform_code > 0 {
        return sform_geometry(path, h, pixdim, unit);
    }
    if let Some(a) = (0..3).find(|&a| pixdim_bad(pixdim[a])) {
        return Err(Error::format(
            path,
            format!(
                "pixdim[{}] = {}: voxel spacing must be finite and non-zero",
                a + 1,
                h.pixdim[a + 1]
            ),
        ));
    }
    for (a, p) in pixdim.iter().enumerate() {
        if *p < 0.0 {
            return Err(Error::format(
                path,
                format!(
                    "pixdim[{}] = {p} is negative (qform and pixdim-only geometry need > 0)",
                    a + 1
                ),
            ));
        }
    }
    if h.qform_code > 0 {
        return qform_geometry(path, h, pixdim, unit);
    }
    tracing::warn!(
        "{}: no sform or qform (both codes 0); orientation unknown, assuming RAS axes at origin 0",
        path.display()
    );
    let direction = DMat3::from_diagonal(DVec3::new(-1.0, -1.0, 1.0));
    Ok((pixdim, DVec3::ZERO, direction))
}

/// A pixdim that cannot be a spacing.
fn pixdim_bad(p: f64) -> bool {
    !p.is_finite() || p == 0.0
}

/// RAS -> LPS: negate the x and y components (`+ 0.0` turns -0.0 into 0.0 for printing).
fn lps(v: DVec3) -> DVec3 {
    DVec3::new(-v.x + 0.0, -v.y + 0.0, v.z + 0.0)
}

/// The geometry of the sform: its columns give the spacing, checked against pixdim where
/// pixdim is set.
fn sform_geometry(path: &Path, h: &NiftiHeader, pixdim: [f64; 3], unit: f64) -> Result<Geometry> {
    let rows = [h.srow_x, h.srow_y, h.srow_z];
    if rows.iter().flatten().any(|v| !v.is_finite()) {
        return Err(Error::format(path, "sform has non-finite entries"));
    }
    let col = |c: usize| {
        lps(DVec3::new(
            rows[0][c] as f64,
            rows[1][c] as f64,
            rows[2][c] as f64,
        )) * unit
    };
    let cols = [col(0), col(1), col(2)];
    let direction = unit_axes(path, cols, "sform")?;
    let mut spacing = [0.0; 3];
    for a in 0..3 {
        spacing[a] = cols[a].length();
        let p = pixdim[a].abs();
        if pixdim_bad(pixdim[a]) {
            tracing::warn!(
                "{}: pixdim[{}] = {}; the sform's spacing {:.6} mm is used",
                path.display(),
                a + 1,
                h.pixdim[a + 1],
                spacing[a]
            );
            continue;
        }
        if ((spacing[a] - p) / p).abs() > PIXDIM_TOLERANCE {
            return Err(Error::format(
                path,
                format!(
                    "sform column {a} is {:.6} mm long but pixdim[{}] is {p:.6} mm: the \
                     header contradicts itself",
                    spacing[a],
                    a + 1
                ),
            ));
        }
    }
    Ok((spacing, col(3), direction))
}

/// The geometry of the qform (a quaternion and an offset) with pixdim's spacing.
fn qform_geometry(path: &Path, h: &NiftiHeader, pixdim: [f64; 3], unit: f64) -> Result<Geometry> {
    let (b, c, d) = (h.quatern_b as f64, h.quatern_c as f64, h.quatern_d as f64);
    let offset = DVec3::new(h.quatern_x as f64, h.quatern_y as f64, h.quatern_z as f64);
    if ![b, c, d].iter().all(|v| v.is_finite()) || !offset.is_finite() {
        return Err(Error::format(path, "qform has non-finite entries"));
    }
    // As nifti1_io.c: a = sqrt(1 - b^2 - c^2 - d^2), renormalising when that is ~0.
    let (a, b, c, d) = {
        let a2 = 1.0 - (b * b + c * c + d * d);
        if a2 < 1e-7 {
            let n = (b * b + c * c + d * d).sqrt();
            (0.0, b / n, c / n, d / n)
        } else {
            (a2.sqrt(), b, c, d)
        }
    };
    let r = DMat3::from_cols(
        DVec3::new(
            a * a + b * b - c * c - d * d,
            2.0 * (b * c + a * d),
            2.0 * (b * d - a * c),
        ),
        DVec3::new(
            2.0 * (b * c - a * d),
            a * a + c * c - b * b - d * d,
            2.0 * (c * d + a * b),
        ),
        DVec3::new(
            2.0 * (b * d + a * c),
            2.0 * (c * d - a * b),
            a * a + d * d - c * c - b * b,
        ),
    );
    // qfac = pixdim[0] = -1 flips the k axis (left-handed voxel grids).
    let qfac = if h.pixdim[0] < 0.0 { -1.0 } else { 1.0 };
    let cols = [lps(r.x_axis), lps(r.y_axis), lps(r.z_axis * qfac)];
    let direction = unit_axes(path, cols, "qform")?;
    Ok((pixdim, lps(offset) * unit, direction))
}
