//! X-ray images for registration: readers (`.npy`, `.exr`, 8/16-bit grey `.png`, DICOM RT
//! Image and DX/CR with the detector geometry of their tags), the
//! conversion of an intensity image to a line integral (`-ln(I / I0)`), masks, and the box
//! pyramid of the coarse-to-fine levels; the geometry an X-ray's DICOM tags state
//! ([`apply_tags`]).
//!
//! An image is row-major, row 0 at the top, as lfdrr writes DRRs. Every reader refuses what it
//! cannot faithfully read (colour PNGs, Fortran-ordered or 3-D NPYs, NaN or infinite pixels)
//! with an error naming the file and the problem.

use std::path::Path;

use crate::error::{Error, Result};
use crate::geometry::{BeamGeometry, Detector};

/// A 2-D image of f32 values.
#[derive(Clone, Debug, PartialEq)]
pub struct Image {
    pub cols: u32,
    pub rows: u32,
    /// Row-major, row 0 at the top.
    pub pixels: Vec<f32>,
}

/// Reads an image by its extension: `.npy` (2-D, or 3-D with one image; f4, f8, u1, u2, i2,
/// u4, i4), `.exr` (its `Y` channel, else its only channel) or `.png` (grey, 8 or 16 bit).
pub fn read_image(path: &Path) -> Result<Image> {
    let (bytes, ext) = read_with_ext(path)?;
    decode_image(path, &bytes, &ext)
}

/// The bytes of the file at `path` and its extension, lowercase.
fn read_with_ext(path: &Path) -> Result<(Vec<u8>, String)> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    let ext = path
        .extension()
        .map(|e| e.to_string_lossy().to_lowercase())
        .unwrap_or_default();
    Ok((bytes, ext))
}

/// [`read_image`] of the file's `bytes`, by its extension `ext`.
fn decode_image(path: &Path, bytes: &[u8], ext: &str) -> Result<Image> {
    let img = match ext {
        "npy" => read_npy(path, bytes)?,
        "exr" => read_exr(path, bytes)?,
        "png" => read_png(path, bytes)?,
        _ => {
            return Err(Error::format(
                path,
                "unknown image format: expected .npy, .exr or .png",
            ))
        }
    };
    if img.cols == 0 || img.rows == 0 {
        return Err(Error::format(path, "the image has no pixels"));
    }
    Ok(img)
}

/// The geometry a DICOM X-ray states, in lfdrr's terms (each `None` when the file is silent).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct XrayTags {
    /// `RT Image`, `DX`, `CR`... (Modality).
    pub modality: Option<String>,
    /// Source to image receptor, mm: RTImageSID (RT Image) or DistanceSourceToDetector (DX/CR).
    pub sid_mm: Option<f64>,
    /// Source to isocenter, mm: RadiationMachineSAD (RT Image) or DistanceSourceToPatient.
    pub sad_mm: Option<f64>,
    /// Pixel pitch at the receptor, mm, `[between columns, between rows]` (DICOM stores the
    /// row spacing first): ImagePlanePixelSpacing (RT Image) or ImagerPixelSpacing (DX/CR).
    pub pitch_mm: Option<[f64; 2]>,
    /// GantryAngle, degrees.
    pub gantry_deg: Option<f64>,
    /// XRayImageReceptorTranslation `x, y` (mm): the receptor's centre off the beam axis, taken
    /// as lfdrr's principal-point offset (along `x_b` and `y_b`, the IEC image-receptor axes).
    pub receptor_offset_mm: Option<[f64; 2]>,
}

/// An X-ray image and what its file says about its geometry.
#[derive(Clone, Debug, PartialEq)]
pub struct Xray {
    pub image: Image,
    pub tags: XrayTags,
}

/// Reads an X-ray: a DICOM file (`.dcm`, or any file with the `DICM` preamble) with its
/// geometry tags, else an image by extension ([`read_image`]).
pub fn read_xray(path: &Path) -> Result<Xray> {
    let (bytes, ext) = read_with_ext(path)?;
    if ext == "dcm" || bytes.get(128..132) == Some(b"DICM") {
        return read_dicom(path);
    }
    Ok(Xray {
        image: decode_image(path, &bytes, &ext)?,
        tags: XrayTags::default(),
    })
}

fn opt_numbers(
    path: &Path,
    obj: &dicom_object::InMemDicomObject,
    tag: dicom_core::Tag,
    name: &str,
    n: usize,
) -> Result<Option<Vec<f64>>> {
    use crate::volume::dicom::numbers;
    match obj.get(tag) {
        None => Ok(None),
        Some(e) if e.to_str().is_ok_and(|v| v.trim().is_empty()) => Ok(None),
        Some(_) => Ok(Some(numbers(path, obj, tag, name, n)?)),
    }
}

fn read_dicom(path: &Path) -> Result<Xray> {
    use crate::volume::dicom::{check_transfer_syntax, monochrome_pixels, opt_number, text};
    use dicom_dictionary_std::tags;
    use dicom_object::{file::ReadPreamble, InMemDicomObject, OpenFileOptions};
    let file = OpenFileOptions::new()
        .read_preamble(ReadPreamble::Auto)
        .open_file(path)
        .map_err(|e| Error::format(path, format!("not a readable DICOM file: {e}")))?;
    check_transfer_syntax(
        path,
        file.meta().transfer_syntax().trim_end_matches(['\0', ' ']),
    )?;
    let obj: &InMemDicomObject = &file;
    if obj.get(tags::PIXEL_DATA).is_none() {
        return Err(Error::format(path, "a DICOM object without pixel data"));
    }
    if let Some(f) = text(obj, tags::NUMBER_OF_FRAMES).filter(|f| !f.is_empty() && f != "1") {
        return Err(Error::format(
            path,
            format!("NumberOfFrames = {f}: one X-ray per file"),
        ));
    }
    if let Some(spp) = text(obj, tags::SAMPLES_PER_PIXEL).filter(|spp| spp != "1") {
        return Err(Error::format(
            path,
            format!("SamplesPerPixel = {spp}: an X-ray is monochrome"),
        ));
    }
    match text(obj, tags::PHOTOMETRIC_INTERPRETATION).as_deref() {
        None | Some("MONOCHROME2") | Some("") => {}
        Some(other) => {
            return Err(Error::format(
                path,
                format!(
                    "PhotometricInterpretation {other}: only MONOCHROME2 (larger values = more \
                     signal) is read"
                ),
            ))
        }
    }
    let (rows, cols, pixels) = monochrome_pixels(path, obj)?;
    let modality = text(obj, tags::MODALITY);
    let rt = modality.as_deref() == Some("RTIMAGE");
    let num = |tag, name: &str| opt_number(path, obj, tag, name);
    let nums = |tag, name: &str, n| opt_numbers(path, obj, tag, name, n);
    let (sid, sad, spacing) = if rt {
        (
            num(tags::RT_IMAGE_SID, "RTImageSID")?,
            num(tags::RADIATION_MACHINE_SAD, "RadiationMachineSAD")?,
            nums(tags::IMAGE_PLANE_PIXEL_SPACING, "ImagePlanePixelSpacing", 2)?,
        )
    } else {
        (
            num(
                tags::DISTANCE_SOURCE_TO_DETECTOR,
                "DistanceSourceToDetector",
            )?,
            num(tags::DISTANCE_SOURCE_TO_PATIENT, "DistanceSourceToPatient")?,
            nums(tags::IMAGER_PIXEL_SPACING, "ImagerPixelSpacing", 2)?,
        )
    };
    for (name, v) in [
        ("source-to-image distance", sid),
        ("source-to-axis distance", sad),
    ] {
        if let Some(v) = v.filter(|v| *v <= 0.0) {
            return Err(Error::format(path, format!("{name} {v} mm: must be > 0")));
        }
    }
    if let Some(ps) = spacing.as_ref().filter(|ps| ps.iter().any(|v| *v <= 0.0)) {
        return Err(Error::format(
            path,
            format!("pixel spacing {ps:?} mm: must be > 0"),
        ));
    }
    let receptor = nums(
        tags::X_RAY_IMAGE_RECEPTOR_TRANSLATION,
        "XRayImageReceptorTranslation",
        3,
    )?;
    Ok(Xray {
        image: Image {
            cols: cols as u32,
            rows: rows as u32,
            pixels,
        },
        tags: XrayTags {
            modality,
            sid_mm: sid,
            sad_mm: sad,
            pitch_mm: spacing.map(|ps| [ps[1], ps[0]]),
            gantry_deg: num(tags::GANTRY_ANGLE, "GantryAngle")?,
            receptor_offset_mm: receptor.map(|t| [t[0], t[1]]),
        },
    })
}

/// Parses the NPY header dictionary's value of `key` (a Python literal up to the next `,`
/// outside parentheses).
fn npy_field<'a>(header: &'a str, key: &str) -> Option<&'a str> {
    let start = header.find(&format!("'{key}'"))? + key.len() + 2;
    let rest = header[start..].trim_start().strip_prefix(':')?.trim_start();
    let mut depth = 0;
    for (i, ch) in rest.char_indices() {
        match ch {
            '(' => depth += 1,
            ')' => {
                depth -= 1;
                if depth == 0 {
                    return Some(&rest[..=i]);
                }
            }
            ',' | '}' if depth == 0 => return Some(rest[..i].trim()),
            _ => {}
        }
    }
    None
}

/// Decodes NPY bytes (as [`read_image`] reads a `.npy`); `path` names them in errors.
pub fn read_npy(path: &Path, b: &[u8]) -> Result<Image> {
    if b.len() < 10 || &b[..6] != b"\x93NUMPY" {
        return Err(Error::format(path, "not an NPY file (bad magic)"));
    }
    let (hlen, hstart) = match b[6] {
        1 => (u16::from_le_bytes([b[8], b[9]]) as usize, 10),
        2 | 3 if b.len() >= 12 => (u32::from_le_bytes([b[8], b[9], b[10], b[11]]) as usize, 12),
        v => {
            return Err(Error::format(
                path,
                format!("NPY version {v} is not supported"),
            ))
        }
    };
    let header = b
        .get(hstart..hstart + hlen)
        .and_then(|h| std::str::from_utf8(h).ok())
        .ok_or_else(|| Error::format(path, "truncated or non-text NPY header"))?;
    let descr = npy_field(header, "descr")
        .ok_or_else(|| Error::format(path, "NPY header without 'descr'"))?
        .trim_matches(|c| c == '\'' || c == '"');
    if npy_field(header, "fortran_order") != Some("False") {
        return Err(Error::format(
            path,
            "a Fortran-ordered NPY (save it C-ordered: np.ascontiguousarray)",
        ));
    }
    let shape_txt = npy_field(header, "shape")
        .ok_or_else(|| Error::format(path, "NPY header without 'shape'"))?;
    let dims: Vec<usize> = shape_txt
        .trim_matches(|c| c == '(' || c == ')')
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| s.parse::<usize>())
        .collect::<std::result::Result<_, _>>()
        .map_err(|_| Error::format(path, format!("bad NPY shape {shape_txt}")))?;
    let (rows, cols) = match dims[..] {
        [r, c] => (r, c),
        [1, r, c] => (r, c),
        _ => {
            return Err(Error::format(
                path,
                format!("NPY shape {shape_txt}: expected one image (rows, cols)"),
            ))
        }
    };
    let data = &b[hstart + hlen..];
    let n = rows
        .checked_mul(cols)
        .ok_or_else(|| Error::format(path, "NPY shape overflows"))?;
    let (size, conv): (usize, fn(&[u8]) -> f32) = match descr {
        "<f4" => (4, |c| f32::from_le_bytes(c.try_into().unwrap())),
        "<f8" => (8, |c| f64::from_le_bytes(c.try_into().unwrap()) as f32),
        "|u1" | "<u1" => (1, |c| c[0] as f32),
        "<u2" => (2, |c| u16::from_le_bytes(c.try_into().unwrap()) as f32),
        "<i2" => (2, |c| i16::from_le_bytes(c.try_into().unwrap()) as f32),
        "<u4" => (4, |c| u32::from_le_bytes(c.try_into().unwrap()) as f32),
        "<i4" => (4, |c| i32::from_le_bytes(c.try_into().unwrap()) as f32),
        other => {
            return Err(Error::format(
                path,
                format!("NPY dtype {other} is not supported (use float32, float64, uint8/16/32 or int16/32, little-endian)"),
            ))
        }
    };
    // Checked: a shape of 2^62 float32 pixels (e.g. from `POST /v1/register`) overflows here,
    // a panic in debug builds and a wrapped byte count in release.
    let expected = n.checked_mul(size).ok_or_else(|| {
        Error::format(path, format!("NPY shape {shape_txt} of {descr} overflows"))
    })?;
    if data.len() != expected {
        return Err(Error::format(
            path,
            format!(
                "{} data bytes for shape {shape_txt} of {descr} ({expected} expected)",
                data.len(),
            ),
        ));
    }
    Ok(Image {
        cols: cols as u32,
        rows: rows as u32,
        pixels: data.chunks(size).map(conv).collect(),
    })
}

/// Decodes EXR bytes (as [`read_image`] reads a `.exr`); `path` names them in errors.
pub(crate) fn read_exr(path: &Path, b: &[u8]) -> Result<Image> {
    use exr::prelude::*;
    let image = read()
        .no_deep_data()
        .largest_resolution_level()
        .all_channels()
        .first_valid_layer()
        .all_attributes()
        .from_buffered(std::io::Cursor::new(b))
        .map_err(|e| crate::Error::format(path, format!("EXR: {e}")))?;
    let layer = &image.layer_data;
    let list = &layer.channel_data.list;
    let ch = list
        .iter()
        .find(|c| c.name.to_string() == "Y")
        .or(if list.len() == 1 { list.first() } else { None })
        .ok_or_else(|| {
            crate::Error::format(
                path,
                format!(
                    "EXR with channels {:?}: expected a `Y` channel or a single channel",
                    list.iter().map(|c| c.name.to_string()).collect::<Vec<_>>()
                ),
            )
        })?;
    let pixels: Vec<f32> = match &ch.sample_data {
        FlatSamples::F32(v) => v.clone(),
        FlatSamples::F16(v) => v.iter().map(|h| h.to_f32()).collect(),
        FlatSamples::U32(v) => v.iter().map(|&u| u as f32).collect(),
    };
    let size = layer.size;
    Ok(self::Image {
        cols: size.width() as u32,
        rows: size.height() as u32,
        pixels,
    })
}

fn read_png(path: &Path, b: &[u8]) -> Result<Image> {
    let mut decoder = png::Decoder::new(std::io::Cursor::new(b));
    decoder.set_transformations(png::Transformations::IDENTITY);
    let mut reader = decoder
        .read_info()
        .map_err(|e| Error::format(path, format!("PNG: {e}")))?;
    let info = reader.info();
    if info.color_type != png::ColorType::Grayscale {
        return Err(Error::format(
            path,
            format!(
                "a {:?} PNG: an X-ray must be one grey channel",
                info.color_type
            ),
        ));
    }
    let depth = info.bit_depth;
    let (cols, rows) = (info.width, info.height);
    let mut buf = vec![0u8; reader.output_buffer_size()];
    let frame = reader
        .next_frame(&mut buf)
        .map_err(|e| Error::format(path, format!("PNG: {e}")))?;
    let data = &buf[..frame.buffer_size()];
    let pixels: Vec<f32> = match depth {
        png::BitDepth::Sixteen => data
            .chunks(2)
            .map(|c| u16::from_be_bytes([c[0], c[1]]) as f32)
            .collect(),
        png::BitDepth::Eight => data.iter().map(|&v| v as f32).collect(),
        d => {
            return Err(Error::format(
                path,
                format!("a {d:?}-bit grey PNG: expected 8 or 16 bits"),
            ))
        }
    };
    Ok(Image { cols, rows, pixels })
}

/// What an X-ray's pixels hold.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum XrayQuantity {
    /// A line integral (any gain and offset: NCC and GC ignore both).
    LineIntegral,
    /// Detected intensity; converted by `-ln(I / I0)`. `i0`: the unattenuated intensity, or
    /// `None` to estimate it from the background.
    Intensity { i0: Option<f64> },
}

/// The unattenuated intensity estimated from the background: the 99.5th percentile of the
/// image (the brightest pixels see the source through air; the percentile ignores hot pixels).
pub fn estimate_i0(pixels: &[f32]) -> f64 {
    let mut v: Vec<f32> = pixels.to_vec();
    let k = ((v.len() as f64 - 1.0) * 0.995).round() as usize;
    let (_, x, _) = v.select_nth_unstable_by(k, |a, b| a.total_cmp(b));
    *x as f64
}

/// Checks every pixel is finite and converts `img` to a line integral. Returns the `I0` used
/// for an intensity image. Refuses a non-positive intensity (and a non-positive or non-finite
/// `I0`) naming the pixel.
pub fn to_line_integral(
    img: &mut Image,
    quantity: XrayQuantity,
    what: &str,
) -> Result<Option<f64>> {
    let cols = img.cols as usize;
    if let Some(i) = img.pixels.iter().position(|v| !v.is_finite()) {
        return Err(Error::param(
            "xray",
            format!(
                "{what}: pixel (row {}, col {}) is {}",
                i / cols,
                i % cols,
                img.pixels[i]
            ),
        ));
    }
    let XrayQuantity::Intensity { i0 } = quantity else {
        return Ok(None);
    };
    if let Some(i) = img.pixels.iter().position(|&v| v <= 0.0) {
        return Err(Error::param(
            "xray",
            format!(
                "{what}: intensity {} at pixel (row {}, col {}): an intensity image must be > 0 \
                 everywhere (is it a line integral? use --xray-quantity line-integral)",
                img.pixels[i],
                i / cols,
                i % cols
            ),
        ));
    }
    let i0 = i0.unwrap_or_else(|| estimate_i0(&img.pixels));
    if !(i0.is_finite() && i0 > 0.0) {
        return Err(Error::param("i0", format!("{i0}: must be finite and > 0")));
    }
    for v in img.pixels.iter_mut() {
        *v = -((*v as f64 / i0).ln()) as f32;
    }
    Ok(Some(i0))
}

/// A mask image: nonzero pixels are inside the region of interest.
pub fn mask_of(img: &Image) -> Vec<bool> {
    img.pixels.iter().map(|&v| v != 0.0).collect()
}

/// The box average of `f x f` blocks (`cols` and `rows` divisible by `f`).
pub fn downsample(pixels: &[f32], cols: u32, rows: u32, f: u32) -> Vec<f32> {
    assert!(
        cols % f == 0 && rows % f == 0,
        "{cols}x{rows} not divisible by {f}"
    );
    let (c, f) = (cols as usize, f as usize);
    let (cc, rc) = (c / f, rows as usize / f);
    let mut out = vec![0.0f32; cc * rc];
    for r in 0..rc {
        for col in 0..cc {
            let mut s = 0.0f64;
            for dr in 0..f {
                for dc in 0..f {
                    s += pixels[(r * f + dr) * c + col * f + dc] as f64;
                }
            }
            out[r * cc + col] = (s / (f * f) as f64) as f32;
        }
    }
    out
}

/// A mask at `f` times coarser: a coarse pixel is inside when all its fine pixels are.
pub fn downsample_mask(mask: &[bool], cols: u32, rows: u32, f: u32) -> Vec<bool> {
    let as_f: Vec<f32> = mask.iter().map(|&m| if m { 1.0 } else { 0.0 }).collect();
    downsample(&as_f, cols, rows, f)
        .into_iter()
        .map(|v| v >= 1.0 - 1e-6)
        .collect()
}

/// `geo` with what the X-ray's DICOM tags state: the pitch (with the image's pixel counts), the
/// source-to-image distance and the receptor offset. A GantryAngle or source-to-axis distance
/// that contradicts a light field's frame is refused; without a field the tag's gantry is used.
pub fn apply_tags(
    geo: &mut BeamGeometry,
    tags: &XrayTags,
    img: &Image,
    name: &str,
    from_field: bool,
) -> Result<()> {
    if *tags == XrayTags::default() {
        return Ok(());
    }
    if let Some(p) = tags.pitch_mm {
        geo.detector = Detector {
            cols: img.cols,
            rows: img.rows,
            pitch_mm: p,
            principal_offset_mm: geo.detector.principal_offset_mm,
        };
    }
    if let Some(o) = tags.receptor_offset_mm {
        geo.detector.principal_offset_mm = o;
    }
    if let Some(s) = tags.sid_mm {
        geo.sid_mm = s;
    }
    if let Some(g) = tags.gantry_deg {
        let d = (g - geo.gantry_deg).rem_euclid(360.0);
        if from_field && d.min(360.0 - d) > 0.5 {
            return Err(Error::param(
                "xray",
                format!(
                    "{name}: GantryAngle {g} deg, but its light field was baked at gantry {} deg \
                     (bake one with --gantry {g})",
                    geo.gantry_deg
                ),
            ));
        }
        geo.gantry_deg = if from_field { geo.gantry_deg } else { g };
    }
    if let Some(s) = tags.sad_mm {
        if from_field && (s - geo.sad_mm).abs() > 0.5 {
            return Err(Error::param(
                "xray",
                format!(
                    "{name}: its source-to-axis distance is {s} mm, its light field's {} mm",
                    geo.sad_mm
                ),
            ));
        }
        if !from_field {
            geo.sad_mm = s;
        }
    }
    geo.validate()?;
    tracing::info!(
        "{name}: geometry from its DICOM tags ({}): {}x{} px of {:?} mm, SID {} mm, gantry {} deg",
        tags.modality.as_deref().unwrap_or("no modality"),
        geo.detector.cols,
        geo.detector.rows,
        geo.detector.pitch_mm,
        geo.sid_mm,
        geo.gantry_deg
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn npy_round_trips_through_lfdrr_writer() {
        let data: Vec<f32> = (0..12).map(|v| v as f32 - 3.5).collect();
        let bytes = crate::output::npy_bytes(&data, &[3, 4]);
        let img = read_npy(Path::new("x.npy"), &bytes).unwrap();
        assert_eq!((img.cols, img.rows), (4, 3));
        assert_eq!(img.pixels, data);
        let stack = crate::output::npy_bytes(&data, &[1, 3, 4]);
        assert_eq!(read_npy(Path::new("x.npy"), &stack).unwrap(), img);
        let two = crate::output::npy_bytes(&data, &[2, 2, 3]);
        let e = read_npy(Path::new("x.npy"), &two).unwrap_err().to_string();
        assert!(e.contains("expected one image"), "{e}");
    }

    /// A shape whose pixel count fits usize but whose byte count does not (2^62 float32
    /// pixels) is refused, not overflowed (`attempt to multiply with overflow` in debug
    /// builds).
    #[test]
    fn npy_shape_whose_bytes_overflow_is_refused() {
        let header =
            "{'descr': '<f4', 'fortran_order': False, 'shape': (4611686018427387904, 1), }";
        let mut bytes = b"\x93NUMPY\x01\x00".to_vec();
        bytes.extend_from_slice(&(header.len() as u16).to_le_bytes());
        bytes.extend_from_slice(header.as_bytes());
        let e = read_npy(Path::new("x.npy"), &bytes)
            .unwrap_err()
            .to_string();
        assert!(e.contains("overflows"), "{e}");
    }

    fn image(cols: u32, rows: u32, pixels: Vec<f32>) -> Image {
        Image { cols, rows, pixels }
    }

    #[test]
    fn intensity_becomes_a_line_integral() {
        let mut img = image(2, 1, vec![100.0, 100.0 * (-2.0f32).exp()]);
        let i0 =
            to_line_integral(&mut img, XrayQuantity::Intensity { i0: Some(100.0) }, "x").unwrap();
        assert_eq!(i0, Some(100.0));
        assert!(img.pixels[0].abs() < 1e-6 && (img.pixels[1] - 2.0).abs() < 1e-5);
        let mut bad = image(2, 1, vec![1.0, 0.0]);
        let e = to_line_integral(&mut bad, XrayQuantity::Intensity { i0: None }, "x")
            .unwrap_err()
            .to_string();
        assert!(e.contains("must be > 0") && e.contains("col 1"), "{e}");
        let mut nan = image(1, 1, vec![f32::NAN]);
        let e = to_line_integral(&mut nan, XrayQuantity::LineIntegral, "x")
            .unwrap_err()
            .to_string();
        assert!(e.contains("NaN"), "{e}");
    }

    #[test]
    fn downsample_averages_blocks() {
        let px: Vec<f32> = (0..16).map(|v| v as f32).collect();
        assert_eq!(downsample(&px, 4, 4, 2), vec![2.5, 4.5, 10.5, 12.5]);
        let mut m = vec![true; 16];
        m[0] = false;
        assert_eq!(downsample_mask(&m, 4, 4, 2), vec![false, true, true, true]);
    }
}
