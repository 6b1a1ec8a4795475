//! DRR image writers; the extension picks the format: `.exr` (one float32 channel `Y`, row 0 at
//! the top), `.npy` (float32, shape rows x cols), `.png` (16-bit grey, windowed preview); `.dcm`
//! (a DICOM RT Image) needs the geometry too and is written by [`crate::clinical::rtimage`].
//! Every write goes to a temporary file renamed into place, so nothing is left half-written.

use std::io::Write;
use std::path::{Path, PathBuf};

use crate::error::{Error, Result};

/// An output format.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ImageFormat {
    Exr,
    Npy,
    Png,
    /// A DICOM RT Image ([`crate::clinical::rtimage`]).
    Dicom,
}

impl ImageFormat {
    /// From a path's extension.
    pub fn from_path(path: &Path) -> Result<Self> {
        match path
            .extension()
            .map(|e| e.to_string_lossy().to_lowercase())
            .as_deref()
        {
            Some("exr") => Ok(ImageFormat::Exr),
            Some("npy") => Ok(ImageFormat::Npy),
            Some("png") => Ok(ImageFormat::Png),
            Some("dcm") => Ok(ImageFormat::Dicom),
            _ => Err(Error::format(
                path,
                "unknown image format: use .exr (float32), .npy (float32), .png (16-bit preview) \
                 or .dcm (DICOM RT Image)",
            )),
        }
    }
}

fn temp_path(path: &Path) -> PathBuf {
    let mut name = path.file_name().unwrap_or_default().to_os_string();
    name.push(format!(".tmp{}", std::process::id()));
    path.with_file_name(name)
}

/// Writes `bytes` atomically: a temp file beside `path`, fsync, rename.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    write_atomic_parts(path, &[bytes])
}

/// [`write_atomic`] of the concatenation of `parts`, without building it in memory (an NPY
/// header and the images' own bytes).
pub fn write_atomic_parts(path: &Path, parts: &[&[u8]]) -> Result<()> {
    let tmp = temp_path(path);
    let res = (|| -> std::io::Result<()> {
        let mut f = std::fs::File::create(&tmp)?;
        for p in parts {
            f.write_all(p)?;
        }
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    if let Err(e) = res {
        let _ = std::fs::remove_file(&tmp);
        return Err(Error::io(path, e));
    }
    Ok(())
}

/// NPY v1.0 bytes of a float32 array of `shape` (C order).
pub fn npy_bytes(data: &[f32], shape: &[usize]) -> Vec<u8> {
    let mut out = npy_header(shape);
    out.extend_from_slice(&f32_le_bytes(data));
    out
}

/// `data` as little-endian bytes: the slice itself on a little-endian machine.
pub fn f32_le_bytes(data: &[f32]) -> std::borrow::Cow<'_, [u8]> {
    if cfg!(target_endian = "little") {
        std::borrow::Cow::Borrowed(bytemuck::cast_slice(data))
    } else {
        std::borrow::Cow::Owned(data.iter().flat_map(|v| v.to_le_bytes()).collect())
    }
}

/// The NPY v1.0 header of a float32 array of `shape` (C order), padded to 64 bytes.
pub fn npy_header(shape: &[usize]) -> Vec<u8> {
    let dims: Vec<String> = shape.iter().map(|d| d.to_string()).collect();
    let shape_txt = if dims.len() == 1 {
        format!("({},)", dims[0])
    } else {
        format!("({})", dims.join(", "))
    };
    let mut header = format!("{{'descr': '<f4', 'fortran_order': False, 'shape': {shape_txt}, }}");
    // Magic (6) + version (2) + header length (2) + header, padded with spaces to 64 bytes, '\n'.
    let total = 10 + header.len() + 1;
    header.push_str(&" ".repeat((64 - total % 64) % 64));
    header.push('\n');
    let mut out = Vec::with_capacity(10 + header.len());
    out.extend_from_slice(b"\x93NUMPY\x01\x00");
    out.extend_from_slice(&(header.len() as u16).to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    out
}

/// OpenEXR bytes: one float32 channel `Y`, `cols x rows`, row 0 at the top.
pub fn exr_bytes(data: &[f32], cols: usize, rows: usize) -> Result<Vec<u8>> {
    use exr::prelude::*;
    let channel = AnyChannel::new("Y", FlatSamples::F32(data.to_vec()));
    let layer = Layer::new(
        (cols, rows),
        LayerAttributes::named("drr"),
        Encoding::SMALL_LOSSLESS,
        AnyChannels::sort(vec![channel].into()),
    );
    let image = Image::from_layer(layer);
    let mut cursor = std::io::Cursor::new(Vec::new());
    image
        .write()
        .to_buffered(&mut cursor)
        .map_err(|e| crate::error::Error::param("image", format!("EXR encoding failed: {e}")))?;
    Ok(cursor.into_inner())
}

/// 16-bit PNG preview, linearly windowed to `[lo, hi]` (min/max of the image when `None`).
pub fn png_bytes(data: &[f32], cols: usize, rows: usize, window: Option<(f32, f32)>) -> Vec<u8> {
    let (lo, hi) = window.unwrap_or_else(|| {
        data.iter()
            .filter(|v| v.is_finite())
            .fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), &v| {
                (a.min(v), b.max(v))
            })
    });
    let span = if hi > lo { hi - lo } else { 1.0 };
    let mut pixels = Vec::with_capacity(data.len() * 2);
    for v in data {
        let x = if v.is_finite() {
            ((v - lo) / span).clamp(0.0, 1.0)
        } else {
            0.0
        };
        pixels.extend_from_slice(&((x * 65535.0).round() as u16).to_be_bytes());
    }
    let mut out = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut out, cols as u32, rows as u32);
        enc.set_color(png::ColorType::Grayscale);
        enc.set_depth(png::BitDepth::Sixteen);
        let mut w = enc.write_header().expect("in-memory PNG header");
        w.write_image_data(&pixels).expect("in-memory PNG data");
    }
    out
}

/// Writes one image in the format its extension names.
pub fn write_image(path: &Path, data: &[f32], cols: usize, rows: usize) -> Result<()> {
    if data.len() != cols * rows {
        return Err(Error::param(
            "image",
            format!("{} values for {cols}x{rows} pixels", data.len()),
        ));
    }
    let bytes = match ImageFormat::from_path(path)? {
        ImageFormat::Exr => exr_bytes(data, cols, rows)?,
        ImageFormat::Npy => {
            return write_atomic_parts(path, &[&npy_header(&[rows, cols]), &f32_le_bytes(data)])
        }
        ImageFormat::Png => png_bytes(data, cols, rows, None),
        ImageFormat::Dicom => return Err(Error::format(
            path,
            "a DICOM RT Image needs its geometry: write it with clinical::rtimage::write_rt_image",
        )),
    };
    write_atomic(path, &bytes)
}

/// The files a stack of `n` images goes to when its format holds one image per file:
/// `stem_0000.ext`, `stem_0001.ext`, ... beside `path`.
pub fn stack_paths(path: &Path, n: usize) -> Vec<PathBuf> {
    let stem = path
        .file_stem()
        .unwrap_or_default()
        .to_string_lossy()
        .to_string();
    let ext = path
        .extension()
        .unwrap_or_default()
        .to_string_lossy()
        .to_string();
    (0..n)
        .map(|i| path.with_file_name(format!("{stem}_{i:04}.{ext}")))
        .collect()
}

/// Writes a stack of images (`n x rows x cols`) as one NPY, or each image to `stem_0000.ext`.
pub fn write_stack(
    path: &Path,
    images: &[f32],
    n: usize,
    cols: usize,
    rows: usize,
) -> Result<Vec<PathBuf>> {
    if ImageFormat::from_path(path)? == ImageFormat::Npy {
        write_atomic_parts(
            path,
            &[&npy_header(&[n, rows, cols]), &f32_le_bytes(images)],
        )?;
        return Ok(vec![path.to_path_buf()]);
    }
    let written = stack_paths(path, n);
    for (p, img) in written.iter().zip(images.chunks(cols * rows)) {
        write_image(p, img, cols, rows)?;
    }
    Ok(written)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn npy_header_is_aligned() {
        let b = npy_bytes(&[1.0, 2.0, 3.0, 4.0, 5.0, 6.0], &[2, 3]);
        let hlen = u16::from_le_bytes([b[8], b[9]]) as usize;
        assert_eq!((10 + hlen) % 64, 0);
        assert_eq!(b.len(), 10 + hlen + 24);
        let h = std::str::from_utf8(&b[10..10 + hlen]).unwrap();
        assert!(h.contains("'shape': (2, 3)"), "{h}");
    }

    #[test]
    fn exr_round_trips() {
        let data: Vec<f32> = (0..12).map(|v| v as f32 * 0.5).collect();
        let bytes = exr_bytes(&data, 4, 3).unwrap();
        let img = read_first_flat_layer_from_file_bytes(&bytes);
        assert_eq!(img, data);
    }

    fn read_first_flat_layer_from_file_bytes(bytes: &[u8]) -> Vec<f32> {
        use exr::prelude::*;
        let image = read()
            .no_deep_data()
            .largest_resolution_level()
            .all_channels()
            .first_valid_layer()
            .all_attributes()
            .from_buffered(std::io::Cursor::new(bytes))
            .unwrap();
        match &image.layer_data.channel_data.list[0].sample_data {
            FlatSamples::F32(v) => v.clone(),
            _ => panic!("not f32"),
        }
    }

    #[test]
    fn unknown_extension_is_refused() {
        let e = write_image(Path::new("/tmp/x.jpg"), &[0.0], 1, 1).unwrap_err();
        assert!(e.to_string().contains("unknown image format"), "{e}");
    }
}
