//! MetaImage reader and writer: `.mha` (header and voxels in one file) and `.mhd` (header, with
//! the voxels in the file named by `ElementDataFile`).
//!
//! MetaImage geometry is already LPS millimetres: `Offset` is the centre of voxel (0,0,0),
//! `ElementSpacing` the spacing along i, j, k. `TransformMatrix` holds 9 numbers that ITK reads as
//! three consecutive axis directions (`transformMatrix[3*a + r]` is component r of axis a, see
//! `itk::MetaImageIO::ReadImageInformation`); the writer emits the same layout, so files round-trip
//! through ITK/SimpleITK/3D Slicer.
//!
//! This module also holds the small helpers the other readers share: sample decoding
//! (`Sample`, `decode`), bounded reads (`read_exact_bounded`), direction-cosine checks
//! (`unit_axes`) and atomic writes (`write_atomic`).

use std::fs::File;
use std::io::{self, BufRead, BufReader, Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use flate2::read::ZlibDecoder;
use glam::{DMat3, DVec3};

use super::Volume;
use crate::error::{Error, Result};

/// A header larger than this is not a MetaImage header (it also bounds what a junk file can make
/// us buffer before we give up).
const MAX_HEADER_BYTES: u64 = 1 << 20;

/// Largest |cos| accepted between two axes that should be perpendicular (about 0.06 degrees):
/// loose enough for cosines stored as float32 or 6-decimal strings, tight enough to catch shear.
const MAX_AXIS_COSINE: f64 = 1e-3;

/// A scalar voxel type as stored on disk (shared with the NIfTI reader).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Sample {
    U8,
    I8,
    U16,
    I16,
    U32,
    I32,
    U64,
    I64,
    F32,
    F64,
}

impl Sample {
    /// Bytes per sample.
    pub(super) fn size(self) -> usize {
        match self {
            Sample::U8 | Sample::I8 => 1,
            Sample::U16 | Sample::I16 => 2,
            Sample::U32 | Sample::I32 | Sample::F32 => 4,
            Sample::U64 | Sample::I64 | Sample::F64 => 8,
        }
    }
}

/// Decodes whole samples from `bytes` to f32 as `slope * v + inter`. The arithmetic is done in f64
/// so int32 and double data lose nothing before the single rounding to f32.
pub(super) fn decode(
    bytes: &[u8],
    sample: Sample,
    big_endian: bool,
    slope: f64,
    inter: f64,
) -> Vec<f32> {
    macro_rules! conv {
        ($t:ty) => {{
            const N: usize = std::mem::size_of::<$t>();
            bytes
                .chunks_exact(N)
                .map(|c| {
                    let mut a = [0u8; N];
                    a.copy_from_slice(c);
                    let v = if big_endian {
                        <$t>::from_be_bytes(a)
                    } else {
                        <$t>::from_le_bytes(a)
                    };
                    (v as f64 * slope + inter) as f32
                })
                .collect()
        }};
    }
    match sample {
        Sample::U8 => conv!(u8),
        Sample::I8 => conv!(i8),
        Sample::U16 => conv!(u16),
        Sample::I16 => conv!(i16),
        Sample::U32 => conv!(u32),
        Sample::I32 => conv!(i32),
        Sample::U64 => conv!(u64),
        Sample::I64 => conv!(i64),
        Sample::F32 => conv!(f32),
        Sample::F64 => conv!(f64),
    }
}

/// Reads exactly `n` bytes from `r`. The buffer grows only with what actually arrives, so a header
/// that claims a huge volume cannot make us allocate it; a short read is reported as truncation.
/// `what` names the data in messages (e.g. "voxel data").
pub(super) fn read_exact_bounded(
    path: &Path,
    r: &mut dyn Read,
    n: usize,
    what: &str,
) -> Result<Vec<u8>> {
    let mut buf = Vec::new();
    let got = r
        .take(n as u64)
        .read_to_end(&mut buf)
        .map_err(|e| stream_error(path, what, e))?;
    if got != n {
        return Err(Error::format(
            path,
            format!("truncated: {got} bytes of {what}, {n} expected"),
        ));
    }
    Ok(buf)
}

/// Reads a compressed stream past its data to its end, so that its trailer is checked (gzip's
/// CRC32 and length, zlib's Adler-32): data whose checksum does not match is refused, not read
/// as a CT.
pub(super) fn check_to_end(path: &Path, r: &mut dyn Read, what: &str) -> Result<()> {
    io::copy(r, &mut io::sink())
        .map(|_| ())
        .map_err(|e| stream_error(path, what, e))
}

/// Maps an I/O error met while decoding a stream: corrupt or cut compressed data is a format
/// problem of the file, anything else (permissions, disk) stays an I/O error.
pub(super) fn stream_error(path: &Path, what: &str, e: io::Error) -> Error {
    match e.kind() {
        io::ErrorKind::InvalidData | io::ErrorKind::InvalidInput | io::ErrorKind::UnexpectedEof => {
            Error::format(path, format!("corrupt or truncated {what}: {e}"))
        }
        _ => Error::io(path, e),
    }
}

/// Normalises three axis vectors (`what` names them in messages) and refuses zero, non-finite or
/// non-perpendicular (sheared) ones: every renderer assumes an orthogonal voxel grid.
pub(super) fn unit_axes(path: &Path, axes: [DVec3; 3], what: &str) -> Result<DMat3> {
    let mut unit = [DVec3::ZERO; 3];
    for (a, (u, v)) in unit.iter_mut().zip(axes).enumerate() {
        let len = v.length();
        if !len.is_finite() || len < 1e-12 {
            return Err(Error::format(
                path,
                format!("{what}: axis {a} is {v:?} (zero or non-finite)"),
            ));
        }
        *u = v / len;
    }
    for (a, b) in [(0, 1), (0, 2), (1, 2)] {
        let c = unit[a].dot(unit[b]);
        if c.abs() > MAX_AXIS_COSINE {
            return Err(Error::format(
                path,
                format!(
                    "{what}: axes {a} and {b} are not perpendicular (cos = {c:.6}); sheared grids \
                     (e.g. gantry tilt) must be resampled first"
                ),
            ));
        }
    }
    Ok(DMat3::from_cols(unit[0], unit[1], unit[2]))
}

/// Writes a file atomically: into a temporary sibling, flushed and synced, then renamed over
/// `path`, so readers never see a half-written file. The temporary is removed on failure.
pub(super) fn write_atomic(
    path: &Path,
    fill: impl FnOnce(&mut dyn Write) -> io::Result<()>,
) -> Result<()> {
    let name = path
        .file_name()
        .ok_or_else(|| Error::format(path, "not a file path"))?;
    let tmp = path.with_file_name(format!(
        ".{}.tmp{}",
        name.to_string_lossy(),
        std::process::id()
    ));
    let result = (|| {
        let mut w = io::BufWriter::new(File::create(&tmp)?);
        fill(&mut w)?;
        let f = w.into_inner().map_err(|e| e.into_error())?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    result.map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        Error::io(path, e)
    })
}

/// The `Key = Value` lines of a header, up to and including `ElementDataFile`.
struct Header {
    path: PathBuf,
    fields: Vec<(String, String)>,
}

impl Header {
    /// Reads header lines from `r`, leaving it positioned just after the `ElementDataFile` line
    /// (where LOCAL data starts).
    fn parse(path: &Path, r: &mut dyn BufRead) -> Result<Self> {
        let mut fields = Vec::new();
        let mut consumed = 0u64;
        let mut line = Vec::new();
        for number in 1.. {
            line.clear();
            let n = r
                .take(MAX_HEADER_BYTES - consumed)
                .read_until(b'\n', &mut line)
                .map_err(|e| Error::io(path, e))?;
            consumed += n as u64;
            if n == 0 {
                let reason = if consumed >= MAX_HEADER_BYTES {
                    "no ElementDataFile line in the first 1 MiB: not a MetaImage header"
                } else if fields.is_empty() {
                    "empty file: not a MetaImage header"
                } else {
                    "no ElementDataFile line (truncated header?)"
                };
                return Err(Error::format(path, reason));
            }
            let text = std::str::from_utf8(&line).map_err(|_| {
                Error::format(
                    path,
                    format!("header line {number} is not text: not a MetaImage file"),
                )
            })?;
            let text = text.trim();
            if text.is_empty() {
                continue;
            }
            let Some((key, value)) = text.split_once('=') else {
                return Err(Error::format(
                    path,
                    format!(
                        "header line {number} is not `Key = Value`: {:?} (not a MetaImage file?)",
                        truncate(text, 60)
                    ),
                ));
            };
            let key = key.trim().to_string();
            let is_last = key.eq_ignore_ascii_case("ElementDataFile");
            fields.push((key, value.trim().to_string()));
            if is_last {
                break;
            }
        }
        Ok(Header {
            path: path.to_path_buf(),
            fields,
        })
    }

    /// The value of the first key among `keys` (ITK spells some keys several ways).
    fn get(&self, keys: &[&str]) -> Option<&str> {
        keys.iter().find_map(|k| {
            self.fields
                .iter()
                .find(|(key, _)| key.eq_ignore_ascii_case(k))
                .map(|(_, v)| v.as_str())
        })
    }

    fn bad(&self, key: &str, value: &str, why: &str) -> Error {
        Error::format(&self.path, format!("{key} = {value}: {why}"))
    }

    /// `n` numbers under the first present key of `keys`, or `None` if none is present.
    fn numbers<T: std::str::FromStr>(&self, keys: &[&str], n: usize) -> Result<Option<Vec<T>>> {
        let Some(value) = self.get(keys) else {
            return Ok(None);
        };
        let parsed: Option<Vec<T>> = value.split_whitespace().map(|s| s.parse().ok()).collect();
        match parsed {
            Some(v) if v.len() == n => Ok(Some(v)),
            _ => Err(self.bad(keys[0], value, &format!("expected {n} numbers"))),
        }
    }

    fn flag(&self, keys: &[&str]) -> Result<Option<bool>> {
        let Some(value) = self.get(keys) else {
            return Ok(None);
        };
        match value.to_ascii_lowercase().as_str() {
            "true" | "1" => Ok(Some(true)),
            "false" | "0" => Ok(Some(false)),
            _ => Err(self.bad(keys[0], value, "expected True or False")),
        }
    }
}

fn truncate(s: &str, n: usize) -> String {
    s.chars().take(n).collect()
}

fn element_type(h: &Header) -> Result<Sample> {
    let value = h
        .get(&["ElementType"])
        .ok_or_else(|| Error::format(&h.path, "no ElementType"))?;
    // MetaIO's MET_LONG/MET_ULONG are 4 bytes (its type table), unlike C's `long` on Unix.
    Ok(match value.to_ascii_uppercase().as_str() {
        "MET_UCHAR" => Sample::U8,
        "MET_CHAR" => Sample::I8,
        "MET_USHORT" => Sample::U16,
        "MET_SHORT" => Sample::I16,
        "MET_UINT" | "MET_ULONG" => Sample::U32,
        "MET_INT" | "MET_LONG" => Sample::I32,
        "MET_ULONG_LONG" => Sample::U64,
        "MET_LONG_LONG" => Sample::I64,
        "MET_FLOAT" => Sample::F32,
        "MET_DOUBLE" => Sample::F64,
        _ => {
            return Err(h.bad(
                "ElementType",
                value,
                "not a supported scalar type (MET_UCHAR, MET_CHAR, MET_SHORT, MET_USHORT, \
                 MET_INT, MET_UINT, MET_LONG_LONG, MET_ULONG_LONG, MET_FLOAT, MET_DOUBLE)",
            ))
        }
    })
}

/// Reads a MetaImage CT (`.mha` or `.mhd`); voxel values are taken as HU.
pub fn read(path: &Path) -> Result<Volume> {
    let file = File::open(path).map_err(|e| Error::io(path, e))?;
    let mut reader = BufReader::new(file);
    let h = Header::parse(path, &mut reader)?;
    // The order of these steps is the order in which header problems are reported.
    let format = voxel_format(&h)?;
    let geometry = geometry(&h)?;
    let nbytes = format.byte_len(path)?;
    let (data, location) = open_data(&h, reader, format.compressed, nbytes)?;
    let bytes = read_voxels(&h, data, format.compressed, nbytes, &location)?;
    let hu = decode(&bytes, format.sample, format.big_endian, 1.0, 0.0);
    drop(bytes);
    Volume::new(
        format.dims,
        geometry.spacing,
        geometry.origin,
        geometry.direction,
        hu,
        Some(path.to_path_buf()),
    )
}

/// What the header says about the voxel array itself (its shape and encoding, not where it is).
struct VoxelFormat {
    dims: [usize; 3],
    sample: Sample,
    big_endian: bool,
    compressed: bool,
}

impl VoxelFormat {
    /// Bytes of decompressed voxel data: `dims` × sample size, refused if it overflows.
    fn byte_len(&self, path: &Path) -> Result<usize> {
        let dims = self.dims;
        dims[0]
            .checked_mul(dims[1])
            .and_then(|v| v.checked_mul(dims[2]))
            .and_then(|v| v.checked_mul(self.sample.size()))
            .ok_or_else(|| Error::format(path, format!("DimSize {dims:?} overflows")))
    }
}

/// Checks the header describes one scalar 3-D binary image and returns its shape and encoding
/// (`ObjectType`, `NDims`, `DimSize`, `ElementNumberOfChannels`, `ElementType`, `BinaryData`,
/// byte order, `CompressedData`).
fn voxel_format(h: &Header) -> Result<VoxelFormat> {
    let path = h.path.as_path();
    if let Some(t) = h.get(&["ObjectType"]) {
        if !t.eq_ignore_ascii_case("Image") {
            return Err(h.bad("ObjectType", t, "only Image is supported"));
        }
    }
    match h.numbers::<i64>(&["NDims"], 1)? {
        Some(v) if v[0] == 3 => {}
        Some(v) => return Err(h.bad("NDims", &v[0].to_string(), "a CT must be 3-D")),
        None => return Err(Error::format(path, "no NDims")),
    }
    let dims_i = h
        .numbers::<i64>(&["DimSize"], 3)?
        .ok_or_else(|| Error::format(path, "no DimSize"))?;
    if dims_i.iter().any(|&d| d <= 0) {
        return Err(h.bad(
            "DimSize",
            h.get(&["DimSize"]).unwrap_or_default(),
            "every size must be positive",
        ));
    }
    let dims = [dims_i[0] as usize, dims_i[1] as usize, dims_i[2] as usize];
    if let Some(c) = h.numbers::<i64>(&["ElementNumberOfChannels"], 1)? {
        if c[0] != 1 {
            return Err(h.bad(
                "ElementNumberOfChannels",
                &c[0].to_string(),
                "a CT has one channel",
            ));
        }
    }
    let sample = element_type(h)?;
    if h.flag(&["BinaryData"])? == Some(false) {
        return Err(Error::format(
            path,
            "BinaryData = False (ASCII voxel data) is not supported",
        ));
    }
    let big_endian = h
        .flag(&["BinaryDataByteOrderMSB", "ElementByteOrderMSB"])?
        .unwrap_or(false);
    let compressed = h.flag(&["CompressedData"])?.unwrap_or(false);
    Ok(VoxelFormat {
        dims,
        sample,
        big_endian,
        compressed,
    })
}

/// Where the voxel grid sits: LPS millimetres, unit axis directions.
struct Geometry {
    spacing: [f64; 3],
    /// Centre of voxel (0,0,0).
    origin: DVec3,
    direction: DMat3,
}

/// `ElementSpacing`, `Offset` and `TransformMatrix` (or their ITK aliases); absent keys take ITK's
/// defaults: unit spacing, zero offset, identity directions.
fn geometry(h: &Header) -> Result<Geometry> {
    let path = h.path.as_path();
    let spacing = h
        .numbers::<f64>(&["ElementSpacing", "ElementSize"], 3)?
        .unwrap_or(vec![1.0; 3]);
    let origin = h
        .numbers::<f64>(&["Offset", "Position", "Origin"], 3)?
        .unwrap_or(vec![0.0; 3]);
    let m = h
        .numbers::<f64>(&["TransformMatrix", "Rotation", "Orientation"], 9)?
        .unwrap_or(vec![1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]);
    // Axis a is `m[3a..3a + 3]` (the layout ITK reads, module doc).
    let axes = [0, 3, 6].map(|i| DVec3::from_slice(&m[i..]));
    let direction = unit_axes(path, axes, "TransformMatrix")?;
    if let Some(o) = h.get(&["AnatomicalOrientation"]) {
        // Informational only: ITK ignores it too, TransformMatrix is the geometry.
        tracing::debug!("{}: AnatomicalOrientation = {o}", path.display());
    }
    Ok(Geometry {
        spacing: [spacing[0], spacing[1], spacing[2]],
        origin: DVec3::new(origin[0], origin[1], origin[2]),
        direction,
    })
}

/// The stream the voxel bytes come from: the rest of the header's own file (`LOCAL`, `local` being
/// positioned just after the header), or the `ElementDataFile` next to it, past its `HeaderSize`
/// bytes. Also returns the location to add to messages about the data: empty for `LOCAL`,
/// `" in FILE"` for a separate data file (errors name the header and that file).
fn open_data(
    h: &Header,
    local: BufReader<File>,
    compressed: bool,
    nbytes: usize,
) -> Result<(Box<dyn Read>, String)> {
    let path = h.path.as_path();
    let data_file = h.get(&["ElementDataFile"]).unwrap_or_default();
    let header_size = h.numbers::<i64>(&["HeaderSize"], 1)?.map(|v| v[0]);
    if data_file.eq_ignore_ascii_case("LOCAL") {
        return Ok((Box::new(local), String::new()));
    }
    if data_file.eq_ignore_ascii_case("LIST")
        || data_file.contains('%')
        || data_file.split_whitespace().count() != 1
    {
        return Err(h.bad(
            "ElementDataFile",
            data_file,
            "slice lists and file patterns are not supported (one data file or LOCAL)",
        ));
    }
    let raw = path
        .parent()
        .unwrap_or_else(|| Path::new("."))
        .join(data_file);
    let location = format!(" in {}", raw.display());
    let mut f = File::open(&raw).map_err(|e| {
        Error::format(
            path,
            format!("ElementDataFile {} cannot be opened: {e}", raw.display()),
        )
    })?;
    // A device or pipe (`/dev/zero`) never ends: its reads would grow to whatever DimSize claims.
    if !f.metadata().is_ok_and(|m| m.is_file()) {
        return Err(h.bad(
            "ElementDataFile",
            data_file,
            &format!("{} is not a regular file", raw.display()),
        ));
    }
    skip_data_header(h, &mut f, &raw, header_size, compressed, nbytes, &location)?;
    Ok((Box::new(BufReader::new(f)), location))
}

/// Positions the separate data file `f` (at `raw`) on its first voxel byte, per `HeaderSize`:
/// absent or 0, the start; `n > 0`, byte `n`; -1 (uncompressed only), the last `nbytes` bytes.
fn skip_data_header(
    h: &Header,
    f: &mut File,
    raw: &Path,
    header_size: Option<i64>,
    compressed: bool,
    nbytes: usize,
    location: &str,
) -> Result<()> {
    match header_size {
        Some(-1) if !compressed => {
            // ITK's convention: the voxels are the last bytes of the file.
            let len = f.metadata().map_err(|e| Error::io(raw, e))?.len();
            let skip = len.checked_sub(nbytes as u64).ok_or_else(|| {
                Error::format(
                    &h.path,
                    format!("truncated: {len} bytes of voxel data{location}, {nbytes} expected"),
                )
            })?;
            f.seek(SeekFrom::Start(skip))
                .map_err(|e| Error::io(raw, e))?;
        }
        Some(n) if n > 0 => {
            f.seek(SeekFrom::Start(n as u64))
                .map_err(|e| Error::io(raw, e))?;
        }
        Some(n) if n < 0 => {
            return Err(h.bad(
                "HeaderSize",
                &n.to_string(),
                "must be >= 0, or -1 for uncompressed data",
            ))
        }
        _ => {}
    }
    Ok(())
}

/// Reads exactly `nbytes` of voxel data from `data`, inflating it first if `compressed` (reading
/// at most `CompressedDataSize` compressed bytes when the header gives it).
fn read_voxels(
    h: &Header,
    mut data: Box<dyn Read>,
    compressed: bool,
    nbytes: usize,
    location: &str,
) -> Result<Vec<u8>> {
    let path = h.path.as_path();
    if compressed {
        let limit = h
            .numbers::<u64>(&["CompressedDataSize"], 1)?
            .map_or(u64::MAX, |v| v[0]);
        let mut z = ZlibDecoder::new(data.take(limit));
        let what = format!("zlib-compressed voxel data{location}");
        let bytes = read_exact_bounded(path, &mut z, nbytes, &what)?;
        check_to_end(path, &mut z, &what)?;
        Ok(bytes)
    } else {
        read_exact_bounded(path, &mut data, nbytes, &format!("voxel data{location}"))
    }
}

/// Writes `vol` as a single-file MetaImage (`.mha`): float32 little-endian HU, uncompressed,
/// `ElementDataFile = LOCAL`, atomically (temp file + rename).
pub fn write_mha(path: &Path, vol: &Volume) -> Result<()> {
    vol.validate()?;
    let m = vol.world_from_voxel;
    let s = vol.spacing_mm;
    let axes = vol.axis_directions();
    let [nx, ny, nz] = vol.dims;
    // `{}` prints the shortest string that parses back to the same f64: geometry round-trips.
    let join = |v: &[f64]| v.iter().map(f64::to_string).collect::<Vec<_>>().join(" ");
    let header = format!(
        "ObjectType = Image\n\
         NDims = 3\n\
         BinaryData = True\n\
         BinaryDataByteOrderMSB = False\n\
         CompressedData = False\n\
         TransformMatrix = {}\n\
         Offset = {}\n\
         CenterOfRotation = 0 0 0\n\
         ElementSpacing = {}\n\
         DimSize = {nx} {ny} {nz}\n\
         ElementType = MET_FLOAT\n\
         ElementDataFile = LOCAL\n",
        join(&axes.map(|a| a.to_array()).concat()),
        join(&m.w_axis.truncate().to_array()),
        join(&s),
    );
    write_atomic(path, |w| {
        w.write_all(header.as_bytes())?;
        // Chunked so a large CT needs no second full-size buffer.
        let mut buf = Vec::with_capacity(1 << 16);
        for chunk in vol.hu.chunks(1 << 14) {
            buf.clear();
            for v in chunk {
                buf.extend_from_slice(&v.to_le_bytes());
            }
            w.write_all(&buf)?;
        }
        Ok(())
    })
}
