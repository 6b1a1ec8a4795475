//! DICOM CT series reader (a directory of single-frame slices) and a writer for test fixtures.
//!
//! Geometry is DICOM patient coordinates (LPS mm), as the volume wants. For a slice with
//! ImagePositionPatient `P`, ImageOrientationPatient `(r, c)` (row and column direction cosines)
//! and PixelSpacing `[Δrow, Δcol]` (the distance between rows, then between columns), voxel
//! (i = column, j = row, k = slice) sits at `P_0 + i Δcol r + j Δrow c + k Δslice n` with
//! `n = r × c`; slices are ordered by `P · n`.
//!
//! Only what a CT volume can faithfully hold is accepted: one series, one orientation and pixel
//! grid, uniform slice spacing, no gantry tilt, uncompressed pixel data. Everything else is refused
//! with a message naming the file and the problem.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use dicom_core::value::PrimitiveValue;
use dicom_core::{DataElement, Tag, VR};
use dicom_dictionary_std::{tags, uids};
use dicom_object::{
    file::ReadPreamble, DefaultDicomObject, FileMetaTableBuilder, InMemDicomObject, OpenFileOptions,
};
use glam::DVec3;

use super::metaimage::{unit_axes, write_atomic};
use super::Volume;
use crate::error::{Error, Result};

/// Largest difference accepted between two slices' ImageOrientationPatient components.
const IOP_TOLERANCE: f64 = 1e-4;
/// Largest difference (mm) accepted between two slices' PixelSpacing values.
const SPACING_TOLERANCE: f64 = 1e-4;
/// Largest in-plane offset between slices, relative to their distance, before it is gantry tilt.
const TILT_TOLERANCE: f64 = 1e-3;
/// Largest deviation of one slice gap from the mean gap, relative to the mean.
const GAP_TOLERANCE: f64 = 0.01;
/// Slices closer than this (mm) along the normal are duplicates.
const DUPLICATE_MM: f64 = 1e-3;

/// The explicit VRs whose element header has a 16-bit length as dicom-encoding reads it; every
/// other VR, known or not, has a 32-bit one (`check_element_lengths`).
const SHORT_LENGTH_VRS: [&[u8; 2]; 24] = [
    b"AE", b"AS", b"AT", b"CS", b"DA", b"DS", b"DT", b"FL", b"FD", b"IS", b"LO", b"LT", b"OV",
    b"PN", b"SH", b"SL", b"SS", b"ST", b"SV", b"TM", b"UI", b"UL", b"US", b"UV",
];

/// One decoded slice and the attributes the series checks need.
struct Slice {
    path: PathBuf,
    series_uid: String,
    iop: [f64; 6],
    ipp: DVec3,
    /// `[between rows, between columns]` in mm, as stored.
    pixel_spacing: [f64; 2],
    rows: usize,
    cols: usize,
    thickness: Option<f64>,
    hu: Vec<f32>,
}

/// Reads a DICOM CT series from `dir` (every file in it that parses as DICOM; non-DICOM files and
/// DICOM objects without pixel data, e.g. RT structure sets, are skipped).
pub fn read_series(dir: &Path) -> Result<Volume> {
    let files = files_in(dir)?;

    let mut slices = Vec::new();
    let mut skipped: Vec<String> = Vec::new();
    for path in &files {
        let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
        check_element_lengths(path, &bytes)?;
        drop(bytes);
        let obj = match OpenFileOptions::new()
            .read_preamble(ReadPreamble::Auto)
            .open_file(path)
        {
            Ok(obj) => obj,
            Err(e) => {
                tracing::debug!("{}: skipped, not DICOM: {e}", path.display());
                skipped.push(format!("{}: not DICOM ({e})", path.display()));
                continue;
            }
        };
        match read_slice(path, &obj)? {
            Some(s) => slices.push(s),
            None => skipped.push(format!("{}: no pixel data", path.display())),
        }
    }
    if slices.is_empty() {
        return Err(Error::format(
            dir,
            format!(
                "no DICOM image in this directory ({} file(s); {})",
                files.len(),
                skipped.first().map_or("it is empty", |s| s.as_str())
            ),
        ));
    }
    if !skipped.is_empty() {
        tracing::debug!("{}: {} files skipped", dir.display(), skipped.len());
    }

    let series: BTreeSet<&str> = slices.iter().map(|s| s.series_uid.as_str()).collect();
    if series.len() > 1 {
        let list: Vec<&str> = series.into_iter().collect();
        return Err(Error::format(
            dir,
            format!(
                "mixed series: {} SeriesInstanceUIDs ({}); put one series per directory",
                list.len(),
                list.join(", ")
            ),
        ));
    }
    check_consistent(&slices)?;
    assemble(dir, slices)
}

/// How the dataset after the file meta group is encoded (the meta group itself is always
/// explicit VR little endian).
#[derive(Clone, Copy, PartialEq, Eq)]
enum Encoding {
    ImplicitLe,
    ExplicitLe,
    ExplicitBe,
}

/// The files directly in `dir`, sorted by path (a series' read order).
pub(crate) fn files_in(dir: &Path) -> Result<Vec<PathBuf>> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|e| Error::io(dir, e))?
        .filter_map(|entry| entry.ok().map(|e| e.path()))
        .filter(|p| p.is_file())
        .collect();
    files.sort();
    Ok(files)
}

/// Refuses a DICOM file (one with the `DICM` magic) in which an element claims more bytes than
/// the file holds, or a numeric element's length is not a whole number of values, before the
/// DICOM parser sees it: the parser allocates every value from its length field (a 2 KiB file
/// claiming a 4 GiB value would make it allocate 4 GiB), and reads a numeric value's whole
/// values only, so that a length of 2 for an 8-byte `FD` leaves it reading the next header 2
/// bytes off (whose "length" it then allocates). Walks the file meta group as the parser does
/// (up to its group length) and then every element header of the dataset, into sequences and
/// items; files the parser refuses anyway are left to it (skipped as not DICOM).
pub(crate) fn check_element_lengths(path: &Path, b: &[u8]) -> Result<()> {
    let start = if b.len() >= 132 && &b[128..132] == b"DICM" {
        132
    } else if b.starts_with(b"DICM") {
        4
    } else {
        return Ok(());
    };
    let w = Walker {
        path,
        b,
        n: b.len(),
    };
    match w.meta_group(start)? {
        Meta::Dataset(i, enc) => w.dataset(i, enc),
        Meta::LeftToParser => Ok(()),
    }
}

/// What the file meta group leaves to walk.
enum Meta {
    /// The dataset, from this offset, in this encoding.
    Dataset(usize, Encoding),
    /// Nothing: a file the parser refuses (or reads) by itself.
    LeftToParser,
}

/// One element header: its tag, its VR bytes if explicit, its length and its value's offset.
type Header = (Tag, Option<[u8; 2]>, u32, usize);

/// [`check_element_lengths`]'s walk over the bytes `b` of the file at `path`.
struct Walker<'a> {
    path: &'a Path,
    b: &'a [u8],
    n: usize,
}

impl Walker<'_> {
    fn corrupt(&self, at: usize, what: String) -> Error {
        let n = self.n;
        Error::format(
            self.path,
            format!("{what} (at byte {at} of {n}): truncated or corrupt DICOM"),
        )
    }

    fn u16_at(&self, i: usize, be: bool) -> u16 {
        let v = [self.b[i], self.b[i + 1]];
        if be {
            u16::from_be_bytes(v)
        } else {
            u16::from_le_bytes(v)
        }
    }

    fn u32_at(&self, i: usize, be: bool) -> u32 {
        let b = self.b;
        let v = [b[i], b[i + 1], b[i + 2], b[i + 3]];
        if be {
            u32::from_be_bytes(v)
        } else {
            u32::from_le_bytes(v)
        }
    }

    /// The header at `i` as dicom-encoding reads it: a 32-bit length for the long-form VRs and
    /// any VR it does not know (read as UN).
    fn header(&self, i: usize, explicit: bool, be: bool) -> Result<Header> {
        let n = self.n;
        if n - i < 8 {
            return Err(self.corrupt(i, "an element header is cut".into()));
        }
        let tag = Tag(self.u16_at(i, be), self.u16_at(i + 2, be));
        if tag.0 == 0xFFFE || !explicit {
            return Ok((tag, None, self.u32_at(i + 4, be), i + 8));
        }
        let vr = [self.b[i + 4], self.b[i + 5]];
        if SHORT_LENGTH_VRS.contains(&&vr) {
            return Ok((tag, Some(vr), self.u16_at(i + 6, be) as u32, i + 8));
        }
        if n - i < 12 {
            return Err(self.corrupt(i, format!("element {tag}'s header is cut")));
        }
        Ok((tag, Some(vr), self.u32_at(i + 8, be), i + 12))
    }

    /// Where the value of the element at `i` ends; refused beyond the file.
    fn value_end(&self, i: usize, tag: Tag, len: u32, value_at: usize) -> Result<usize> {
        value_at
            .checked_add(len as usize)
            .filter(|&e| e <= self.n)
            .ok_or_else(|| self.corrupt(i, format!("element {tag} claims {len} bytes")))
    }

    /// The file meta group at `start`: explicit VR little endian, as long as its group length
    /// says; its transfer syntax gives the dataset's encoding.
    fn meta_group(&self, start: usize) -> Result<Meta> {
        let (tag, _, len, at) = self.header(start, true, false)?;
        if tag != Tag(0x0002, 0x0000) || len != 4 || self.n < at + 4 {
            return Ok(Meta::LeftToParser);
        }
        let group_length = self.u32_at(at, false);
        let mut i = at + 4;
        let mut consumed = 0u32;
        let mut enc = Encoding::ExplicitLe;
        while consumed < group_length {
            let (tag, _, len, value_at) = self.header(i, true, false)?;
            if len == u32::MAX {
                return Ok(Meta::LeftToParser);
            }
            let end = self.value_end(i, tag, len, value_at)?;
            if tag == tags::TRANSFER_SYNTAX_UID {
                let uid = String::from_utf8_lossy(&self.b[value_at..end]);
                let uid = uid.trim_end_matches(['\0', ' ']);
                enc = match uid {
                    uids::IMPLICIT_VR_LITTLE_ENDIAN => Encoding::ImplicitLe,
                    "1.2.840.10008.1.2.2" => Encoding::ExplicitBe,
                    // deflated: the dataset cannot be walked without inflating it; refused by
                    // name
                    "1.2.840.10008.1.2.1.99" => {
                        check_transfer_syntax(self.path, uid)?;
                        return Ok(Meta::LeftToParser);
                    }
                    _ => Encoding::ExplicitLe,
                };
            }
            consumed = consumed
                .saturating_add((value_at - i) as u32)
                .saturating_add(len);
            i = end;
        }
        Ok(Meta::Dataset(i, enc))
    }

    /// Every element header of the dataset from `i`, into sequences and items: each value
    /// inside the file and a whole number of its VR's values.
    fn dataset(&self, mut i: usize, enc: Encoding) -> Result<()> {
        let (explicit, be) = (enc != Encoding::ImplicitLe, enc == Encoding::ExplicitBe);
        let mut in_fragments = false;
        while i < self.n {
            let (tag, vr, len, value_at) = self.header(i, explicit, be)?;
            let vr = vr.or_else(|| dictionary_vr(tag));
            if len == u32::MAX {
                // undefined length: its items (or, for pixel data, its fragments) follow
                in_fragments = tag == tags::PIXEL_DATA;
                i = value_at;
                continue;
            }
            let end = self.value_end(i, tag, len, value_at)?;
            let width = match vr.as_ref().map(|v| &v[..]) {
                Some(b"US" | b"SS" | b"OW") => 2,
                Some(b"AT" | b"FL" | b"OF" | b"SL" | b"UL" | b"OL") => 4,
                Some(b"FD" | b"OD" | b"SV" | b"UV" | b"OV") => 8,
                _ => 1,
            };
            if len % width != 0 {
                let vr = String::from_utf8_lossy(&vr.unwrap_or_default()).into_owned();
                return Err(self.corrupt(
                    i,
                    format!("element {tag} ({vr}) is {len} bytes long, not a whole number of {width}-byte values"),
                ));
            }
            if tag == Tag(0xFFFE, 0xE0DD) {
                in_fragments = false;
            }
            // A sequence's items, and an item's elements (not a pixel fragment's bytes), are
            // walked.
            let descend = vr == Some(*b"SQ") || (tag == Tag(0xFFFE, 0xE000) && !in_fragments);
            i = if descend { value_at } else { end };
        }
        Ok(())
    }
}

/// The VR the standard dictionary gives `tag` (an implicit-VR file's), when it gives one.
fn dictionary_vr(tag: Tag) -> Option<[u8; 2]> {
    use dicom_core::dictionary::{DataDictionary, DataDictionaryEntry, VirtualVr};
    match dicom_dictionary_std::StandardDataDictionary
        .by_tag(tag)
        .map(|e| e.vr())
    {
        Some(VirtualVr::Exact(v)) if tag.0 != 0xFFFE => {
            let s = v.to_string();
            let s = s.as_bytes();
            Some([s[0], s[1]])
        }
        _ => None,
    }
}

/// The transfer syntaxes whose pixel data we can read as is.
pub(crate) fn check_transfer_syntax(path: &Path, uid: &str) -> Result<()> {
    if uid == uids::IMPLICIT_VR_LITTLE_ENDIAN || uid == uids::EXPLICIT_VR_LITTLE_ENDIAN {
        return Ok(());
    }
    let name = match uid {
        "1.2.840.10008.1.2.2" => "Explicit VR Big Endian (retired)",
        "1.2.840.10008.1.2.1.99" => "Deflated Explicit VR Little Endian",
        "1.2.840.10008.1.2.1.98" => "Encapsulated Uncompressed Explicit VR Little Endian",
        "1.2.840.10008.1.2.4.50" => "JPEG Baseline",
        "1.2.840.10008.1.2.4.51" => "JPEG Extended",
        "1.2.840.10008.1.2.4.57" => "JPEG Lossless",
        "1.2.840.10008.1.2.4.70" => "JPEG Lossless SV1",
        "1.2.840.10008.1.2.4.80" => "JPEG-LS Lossless",
        "1.2.840.10008.1.2.4.81" => "JPEG-LS Near-Lossless",
        "1.2.840.10008.1.2.4.90" => "JPEG 2000 Lossless",
        "1.2.840.10008.1.2.4.91" => "JPEG 2000",
        "1.2.840.10008.1.2.4.201" => "HTJ2K Lossless",
        "1.2.840.10008.1.2.4.203" => "HTJ2K",
        "1.2.840.10008.1.2.5" => "RLE Lossless",
        _ => "unknown",
    };
    Err(Error::format(
        path,
        format!(
            "transfer syntax {uid} ({name}) is not supported: only uncompressed little-endian \
             pixel data; decompress the series first (e.g. `gdcmconv --raw` or `dcmdjpeg`)"
        ),
    ))
}

pub(crate) fn missing(path: &Path, name: &str, tag: Tag) -> Error {
    Error::format(path, format!("missing {name} {tag}"))
}

/// `n` numbers of a (multi-valued) numeric attribute.
pub(crate) fn numbers(
    path: &Path,
    obj: &InMemDicomObject,
    tag: Tag,
    name: &str,
    n: usize,
) -> Result<Vec<f64>> {
    let elem = obj.get(tag).ok_or_else(|| missing(path, name, tag))?;
    let v = elem
        .to_multi_float64()
        .map_err(|e| Error::format(path, format!("{name} {tag} is not numeric: {e}")))?;
    if v.len() != n || v.iter().any(|x| !x.is_finite()) {
        return Err(Error::format(
            path,
            format!("{name} {tag} = {v:?}: expected {n} finite numbers"),
        ));
    }
    Ok(v)
}

pub(crate) fn opt_number(
    path: &Path,
    obj: &InMemDicomObject,
    tag: Tag,
    name: &str,
) -> Result<Option<f64>> {
    match obj.get(tag) {
        None => Ok(None),
        // Type 2 attributes may be present but empty.
        Some(e) if e.to_str().is_ok_and(|v| v.trim().is_empty()) => Ok(None),
        Some(_) => Ok(Some(numbers(path, obj, tag, name, 1)?[0])),
    }
}

pub(crate) fn uint(path: &Path, obj: &InMemDicomObject, tag: Tag, name: &str) -> Result<u32> {
    let elem = obj.get(tag).ok_or_else(|| missing(path, name, tag))?;
    elem.to_int::<u32>().map_err(|e| {
        Error::format(
            path,
            format!("{name} {tag} is not an unsigned integer: {e}"),
        )
    })
}

pub(crate) fn text(obj: &InMemDicomObject, tag: Tag) -> Option<String> {
    obj.get(tag)
        .and_then(|e| e.to_str().ok())
        .map(|s| s.trim_end_matches(['\0', ' ']).trim().to_string())
}

/// Decodes one slice; `None` when the object has no pixel data (not an image).
fn read_slice(path: &Path, file: &DefaultDicomObject) -> Result<Option<Slice>> {
    let obj: &InMemDicomObject = file;
    if obj.get(tags::PIXEL_DATA).is_none() {
        tracing::debug!("{}: skipped, no pixel data", path.display());
        return Ok(None);
    }
    check_transfer_syntax(
        path,
        file.meta().transfer_syntax().trim_end_matches(['\0', ' ']),
    )?;
    if let Some(m) = text(obj, tags::MODALITY) {
        if m != "CT" {
            tracing::warn!(
                "{}: Modality is {m}, not CT; values are taken as HU",
                path.display()
            );
        }
    }
    if obj.get(tags::SAMPLES_PER_PIXEL).is_some() {
        let spp = uint(path, obj, tags::SAMPLES_PER_PIXEL, "SamplesPerPixel")?;
        if spp != 1 {
            return Err(Error::format(
                path,
                format!("SamplesPerPixel = {spp}: a CT slice is monochrome"),
            ));
        }
    }
    if let Some(frames) = text(obj, tags::NUMBER_OF_FRAMES) {
        if !frames.is_empty() && frames != "1" {
            return Err(Error::format(
                path,
                format!("NumberOfFrames = {frames}: multi-frame (enhanced) CT is not supported"),
            ));
        }
    }

    let series_uid = text(obj, tags::SERIES_INSTANCE_UID)
        .ok_or_else(|| missing(path, "SeriesInstanceUID", tags::SERIES_INSTANCE_UID))?;
    let attr = |tag, name, n| numbers(path, obj, tag, name, n);
    let iop = attr(
        tags::IMAGE_ORIENTATION_PATIENT,
        "ImageOrientationPatient",
        6,
    )?;
    let ipp = attr(tags::IMAGE_POSITION_PATIENT, "ImagePositionPatient", 3)?;
    let ps = attr(tags::PIXEL_SPACING, "PixelSpacing", 2)?;
    let thickness = opt_number(path, obj, tags::SLICE_THICKNESS, "SliceThickness")?;
    let (rows, cols, hu) = monochrome_pixels(path, obj)?;

    Ok(Some(Slice {
        path: path.to_path_buf(),
        series_uid,
        iop: [iop[0], iop[1], iop[2], iop[3], iop[4], iop[5]],
        ipp: DVec3::new(ipp[0], ipp[1], ipp[2]),
        pixel_spacing: [ps[0], ps[1]],
        rows,
        cols,
        thickness,
        hu,
    }))
}

/// The pixels of a single-frame monochrome image (`obj` read from `path`): Rows x Columns
/// values, row-major, with RescaleSlope / RescaleIntercept applied (BitsStored masked, signed
/// samples sign-extended). Uncompressed pixel data only; everything else is refused by name.
pub(crate) fn monochrome_pixels(
    path: &Path,
    obj: &InMemDicomObject,
) -> Result<(usize, usize, Vec<f32>)> {
    let pixel_data = obj
        .get(tags::PIXEL_DATA)
        .ok_or_else(|| missing(path, "PixelData", tags::PIXEL_DATA))?;
    let rows = uint(path, obj, tags::ROWS, "Rows")? as usize;
    let cols = uint(path, obj, tags::COLUMNS, "Columns")? as usize;
    if rows == 0 || cols == 0 {
        return Err(Error::format(
            path,
            format!("Rows x Columns = {rows} x {cols}: empty image"),
        ));
    }
    let slope = opt_number(path, obj, tags::RESCALE_SLOPE, "RescaleSlope")?.unwrap_or(1.0);
    let intercept =
        opt_number(path, obj, tags::RESCALE_INTERCEPT, "RescaleIntercept")?.unwrap_or(0.0);
    if slope == 0.0 || !slope.is_finite() || !intercept.is_finite() {
        return Err(Error::format(
            path,
            format!(
                "RescaleSlope {slope}, RescaleIntercept {intercept}: the rescale must be finite \
                 with a non-zero slope (slope 0 makes every voxel the intercept)"
            ),
        ));
    }

    let bits_allocated = uint(path, obj, tags::BITS_ALLOCATED, "BitsAllocated")?;
    let bits_stored = match obj.get(tags::BITS_STORED) {
        Some(_) => uint(path, obj, tags::BITS_STORED, "BitsStored")?,
        None => bits_allocated,
    };
    let signed = uint(path, obj, tags::PIXEL_REPRESENTATION, "PixelRepresentation")?;
    if ![8, 16, 32].contains(&bits_allocated) || bits_stored == 0 || bits_stored > bits_allocated {
        return Err(Error::format(
            path,
            format!(
                "BitsAllocated {bits_allocated} / BitsStored {bits_stored}: only 8, 16 or 32 \
                 allocated bits holding at most that many stored bits are supported"
            ),
        ));
    }
    if signed > 1 {
        return Err(Error::format(
            path,
            format!("PixelRepresentation = {signed}: must be 0 or 1"),
        ));
    }
    if let Some(hb) = obj.get(tags::HIGH_BIT).and_then(|e| e.to_int::<u32>().ok()) {
        if hb + 1 != bits_stored {
            return Err(Error::format(
                path,
                format!(
                    "HighBit {hb} with BitsStored {bits_stored}: only HighBit = BitsStored - 1"
                ),
            ));
        }
    }

    let bytes = pixel_data.to_bytes().map_err(|e| {
        Error::format(
            path,
            format!("pixel data cannot be read as native (uncompressed) samples: {e}"),
        )
    })?;
    let per = bits_allocated as usize / 8;
    let need = rows * cols * per;
    if bytes.len() < need {
        return Err(Error::format(
            path,
            format!(
                "truncated pixel data: {} bytes for {rows} x {cols} x {bits_allocated} bits ({need} \
                 expected)",
                bytes.len()
            ),
        ));
    }
    // Mask to BitsStored (high bits may carry overlays) and sign-extend signed samples.
    let shift = 64 - bits_stored;
    let hu = bytes[..need]
        .chunks_exact(per)
        .map(|c| {
            let mut raw = [0u8; 8];
            raw[..per].copy_from_slice(c);
            let u = u64::from_le_bytes(raw) << shift;
            let v = if signed == 1 {
                ((u as i64) >> shift) as f64
            } else {
                (u >> shift) as f64
            };
            (v * slope + intercept) as f32
        })
        .collect();

    Ok((rows, cols, hu))
}

/// Every slice must share the first one's orientation, pixel spacing and size.
fn check_consistent(slices: &[Slice]) -> Result<()> {
    let first = &slices[0];
    for s in &slices[1..] {
        let differs = |what: &str, a: String, b: String| {
            Error::format(
                &s.path,
                format!(
                    "{what} is {b}, but {a} in {}: not one CT volume",
                    first.path.display()
                ),
            )
        };
        let apart = |what: &str, a: &[f64], b: &[f64], tolerance: f64| {
            if a.iter().zip(b).any(|(x, y)| (x - y).abs() > tolerance) {
                return Err(differs(what, format!("{a:?}"), format!("{b:?}")));
            }
            Ok(())
        };
        apart("ImageOrientationPatient", &first.iop, &s.iop, IOP_TOLERANCE)?;
        apart(
            "PixelSpacing",
            &first.pixel_spacing,
            &s.pixel_spacing,
            SPACING_TOLERANCE,
        )?;
        if (first.rows, first.cols) != (s.rows, s.cols) {
            return Err(differs(
                "Rows x Columns",
                format!("{} x {}", first.rows, first.cols),
                format!("{} x {}", s.rows, s.cols),
            ));
        }
    }
    Ok(())
}

/// Sorts the slices along the normal, checks the stack is a regular grid and builds the volume.
fn assemble(dir: &Path, mut slices: Vec<Slice>) -> Result<Volume> {
    let f = &slices[0];
    let (r, c) = (
        DVec3::from_slice(&f.iop[..3]),
        DVec3::from_slice(&f.iop[3..]),
    );
    let axes = unit_axes(&f.path, [r, c, r.cross(c)], "ImageOrientationPatient")?;
    let normal = axes.z_axis;
    slices.sort_by(|a, b| a.ipp.dot(normal).total_cmp(&b.ipp.dot(normal)));

    for w in slices.windows(2) {
        let gap = (w[1].ipp - w[0].ipp).dot(normal);
        if gap < DUPLICATE_MM {
            return Err(Error::format(
                &w[1].path,
                format!(
                    "duplicate slice position ({:.4} mm along the normal, as {})",
                    w[1].ipp.dot(normal),
                    w[0].path.display()
                ),
            ));
        }
    }
    let p0 = slices[0].ipp;
    for s in &slices[1..] {
        let v = s.ipp - p0;
        let off = (v - v.dot(normal) * normal).length();
        if off > TILT_TOLERANCE * v.length() {
            return Err(Error::format(
                &s.path,
                format!(
                    "gantry tilt or sheared stack: this slice is offset {off:.4} mm in-plane from \
                     {} over {:.4} mm along the normal; resample the series to an orthogonal grid \
                     first",
                    slices[0].path.display(),
                    v.dot(normal)
                ),
            ));
        }
    }
    let n = slices.len();
    let step = if n > 1 {
        let mean = (slices[n - 1].ipp - p0).dot(normal) / (n - 1) as f64;
        for w in slices.windows(2) {
            let gap = (w[1].ipp - w[0].ipp).dot(normal);
            if (gap - mean).abs() > GAP_TOLERANCE * mean {
                return Err(Error::format(
                    &w[1].path,
                    format!(
                        "non-uniform slice spacing: {gap:.4} mm from {}, mean {mean:.4} mm \
                         (missing or extra slice?)",
                        w[0].path.display()
                    ),
                ));
            }
        }
        mean
    } else {
        let t = slices[0].thickness.filter(|t| *t > 0.0);
        tracing::warn!(
            "{}: a single slice; spacing along k taken from SliceThickness ({t:?}, else 1 mm)",
            dir.display()
        );
        t.unwrap_or(1.0)
    };

    let [rows, cols] = [slices[0].rows, slices[0].cols];
    let [row_spacing, col_spacing] = slices[0].pixel_spacing;
    let mut hu = Vec::with_capacity(rows * cols * n);
    for s in &mut slices {
        hu.append(&mut s.hu);
    }
    Volume::new(
        [cols, rows, n],
        [col_spacing, row_spacing, step],
        p0,
        axes,
        hu,
        Some(dir.to_path_buf()),
    )
}

/// A DICOM decimal string (at most 16 characters) as close to `v` as fits.
pub(crate) fn ds(v: f64) -> String {
    for prec in (0..=12).rev() {
        let s = format!("{v:.prec$}");
        let s = if s.contains('.') {
            s.trim_end_matches('0').trim_end_matches('.').to_string()
        } else {
            s
        };
        let s = if s == "-0" { "0".to_string() } else { s };
        if s.len() <= 16 {
            return s;
        }
    }
    (0..=9)
        .rev()
        .map(|p| format!("{v:.p$e}"))
        .find(|s| s.len() <= 16)
        .unwrap_or_else(|| format!("{v:.0e}"))
}

pub(crate) fn ds_multi(values: &[f64]) -> PrimitiveValue {
    PrimitiveValue::Strs(values.iter().map(|v| ds(*v)).collect())
}

/// A fresh `2.25.<128-bit number>` root (UUID-derived UIDs, PS3.5 B.2), unique per call.
pub(crate) fn uid_root() -> String {
    static COUNTER: AtomicU64 = AtomicU64::new(0);
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos());
    let mut x = nanos
        ^ ((std::process::id() as u128) << 64)
        ^ ((COUNTER.fetch_add(1, Ordering::Relaxed) as u128) << 96);
    // splitmix-style scrambling so nearby calls give unrelated-looking numbers
    x = x.wrapping_mul(0x9e37_79b9_7f4a_7c15_f39c_c060_5ced_c835);
    x ^= x >> 61;
    format!("2.25.{}", x >> 1)
}

/// Writes `vol` as a CT series in `dir` (created if needed): one Explicit VR Little Endian CT
/// Image Storage file per k slice, int16 with RescaleSlope 1 and a RescaleIntercept chosen so every
/// HU fits (values are rounded to whole HU). The volume's k axis must be perpendicular to its
/// slices (no shear); if it points against `i × j`, a reader orders the slices the other way.
pub fn write_series(dir: &Path, vol: &Volume) -> Result<()> {
    vol.validate()?;
    let m = vol.world_from_voxel;
    let [nx, ny, nz] = vol.dims;
    let [ai, aj, ak] = vol.axis_directions();
    let normal = ai.cross(aj);
    if (ak.dot(normal).abs() - 1.0).abs() > 1e-6 || (ai.dot(aj)).abs() > 1e-6 {
        return Err(Error::format(
            dir,
            "cannot write as a DICOM series: the voxel axes are not orthonormal (sheared grid)",
        ));
    }
    if nx > u16::MAX as usize || ny > u16::MAX as usize {
        return Err(Error::format(
            dir,
            format!("cannot write {nx} x {ny} slices: DICOM Rows/Columns are 16-bit"),
        ));
    }
    let intercept = rescale_intercept(dir, vol)?;

    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let root = uid_root();
    let (study, series, frame) = (
        format!("{root}.1"),
        format!("{root}.2"),
        format!("{root}.3"),
    );
    let iop = [ai.x, ai.y, ai.z, aj.x, aj.y, aj.z];
    let plane = nx * ny;
    for k in 0..nz {
        let ipp = m.transform_point3(DVec3::new(0.0, 0.0, k as f64));
        let instance = format!("{root}.4.{}", k + 1);
        let pixels_len = plane * 2;
        let mut pixels = Vec::with_capacity(pixels_len);
        for v in &vol.hu[k * plane..(k + 1) * plane] {
            let q = (v.round() as f64 - intercept) as i16;
            pixels.extend_from_slice(&q.to_le_bytes());
        }
        let slice = SliceOut {
            k,
            instance: &instance,
            uids: [&study, &series, &frame],
            ipp,
            iop,
            normal,
            intercept,
        };
        let obj = slice_object(vol, &slice, pixels);
        let file = obj
            .with_meta(FileMetaTableBuilder::new().transfer_syntax(uids::EXPLICIT_VR_LITTLE_ENDIAN))
            .map_err(|e| Error::format(dir, format!("cannot build the DICOM file meta: {e}")))?;
        let path = dir.join(format!("slice_{k:04}.dcm"));
        // Encode in memory first: the encoder's own buffered writer would drop a late I/O error.
        let mut bytes = Vec::with_capacity(pixels_len + 4096);
        file.write_all(&mut bytes)
            .map_err(|e| Error::format(&path, format!("cannot encode the DICOM slice: {e}")))?;
        write_atomic(&path, |w| w.write_all(&bytes))?;
    }
    Ok(())
}

/// The rescale intercept of a series of `vol` with slope 1: scanners' usual -1024 when the HU
/// range fits int16 with it (it exercises the rescale path), else the range's centre; refused
/// when the range is wider than int16.
fn rescale_intercept(dir: &Path, vol: &Volume) -> Result<f64> {
    let (lo, hi) = vol
        .hu
        .iter()
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), &v| {
            (lo.min(v), hi.max(v))
        });
    let (lo, hi) = (lo.round() as f64, hi.round() as f64);
    if hi - lo > 65535.0 {
        return Err(Error::format(
            dir,
            format!("HU range [{lo}, {hi}] does not fit int16 with slope 1"),
        ));
    }
    let fits = |b: f64| lo - b >= i16::MIN as f64 && hi - b <= i16::MAX as f64;
    Ok(if fits(-1024.0) {
        -1024.0
    } else {
        ((lo + hi) / 2.0).round()
    })
}

/// What differs between the slices of a series written by [`write_series`].
struct SliceOut<'a> {
    k: usize,
    instance: &'a str,
    /// Study, series and frame of reference.
    uids: [&'a str; 3],
    ipp: DVec3,
    iop: [f64; 6],
    normal: DVec3,
    intercept: f64,
}

/// Slice `s.k` of `vol` as a CT Image object with its `pixels` (int16, little endian).
fn slice_object(vol: &Volume, s: &SliceOut, pixels: Vec<u8>) -> InMemDicomObject {
    let [nx, ny, _] = vol.dims;
    let sp = vol.spacing_mm;
    let (k, ipp, iop, normal, intercept, instance) =
        (s.k, s.ipp, s.iop, s.normal, s.intercept, s.instance);
    let [study, series, frame] = s.uids;
    let str_elem = |tag: Tag, vr: VR, v: &str| DataElement::new(tag, vr, PrimitiveValue::from(v));
    let us = |tag: Tag, v: u16| DataElement::new(tag, VR::US, PrimitiveValue::from(v));
    InMemDicomObject::from_element_iter([
        DataElement::new(
            tags::IMAGE_TYPE,
            VR::CS,
            PrimitiveValue::Strs(
                ["DERIVED", "SECONDARY", "AXIAL"]
                    .map(String::from)
                    .into_iter()
                    .collect(),
            ),
        ),
        str_elem(tags::SOP_CLASS_UID, VR::UI, uids::CT_IMAGE_STORAGE),
        str_elem(tags::SOP_INSTANCE_UID, VR::UI, instance),
        str_elem(tags::MODALITY, VR::CS, "CT"),
        str_elem(tags::MANUFACTURER, VR::LO, "lfdrr"),
        str_elem(tags::PATIENT_NAME, VR::PN, "lfdrr^fixture"),
        str_elem(tags::PATIENT_ID, VR::LO, "lfdrr"),
        str_elem(tags::SLICE_THICKNESS, VR::DS, &ds(sp[2])),
        str_elem(tags::STUDY_INSTANCE_UID, VR::UI, study),
        str_elem(tags::SERIES_INSTANCE_UID, VR::UI, series),
        str_elem(tags::SERIES_NUMBER, VR::IS, "1"),
        str_elem(tags::INSTANCE_NUMBER, VR::IS, &(k + 1).to_string()),
        DataElement::new(
            tags::IMAGE_POSITION_PATIENT,
            VR::DS,
            ds_multi(&[ipp.x, ipp.y, ipp.z]),
        ),
        DataElement::new(tags::IMAGE_ORIENTATION_PATIENT, VR::DS, ds_multi(&iop)),
        str_elem(tags::FRAME_OF_REFERENCE_UID, VR::UI, frame),
        str_elem(tags::SLICE_LOCATION, VR::DS, &ds(ipp.dot(normal))),
        us(tags::SAMPLES_PER_PIXEL, 1),
        str_elem(tags::PHOTOMETRIC_INTERPRETATION, VR::CS, "MONOCHROME2"),
        us(tags::ROWS, ny as u16),
        us(tags::COLUMNS, nx as u16),
        DataElement::new(tags::PIXEL_SPACING, VR::DS, ds_multi(&[sp[1], sp[0]])),
        us(tags::BITS_ALLOCATED, 16),
        us(tags::BITS_STORED, 16),
        us(tags::HIGH_BIT, 15),
        us(tags::PIXEL_REPRESENTATION, 1),
        str_elem(tags::RESCALE_INTERCEPT, VR::DS, &ds(intercept)),
        str_elem(tags::RESCALE_SLOPE, VR::DS, "1"),
        str_elem(tags::RESCALE_TYPE, VR::LO, "HU"),
        DataElement::new(tags::PIXEL_DATA, VR::OW, PrimitiveValue::from(pixels)),
    ])
}
