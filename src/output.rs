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

/// The window [`png_bytes`] applies when given none: min and max of the finite values.
pub fn min_max(data: &[f32]) -> (f32, f32) {
    data.iter()
        .filter(|v| v.is_finite())
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), &v| {
            (a.min(v), b.max(v))
        })
}

/// 16-bit PNG preview, linearly windowed to `[lo, hi]` (min/max of the image when `None`).
pub fn png_bytes(data: &[f32], cols: usize, rows: usize, window: Option<(f32, f32)>) -> Vec<u8> {
    let (lo, hi) = window.unwrap_or_else(|| min_max(data));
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

/// Refuses an image whose `data` is not `cols x rows` values.
pub fn check_len(data: &[f32], cols: usize, rows: usize) -> Result<()> {
    if data.len() != cols * rows {
        return Err(Error::param(
            "image",
            format!("{} values for {cols}x{rows} pixels", data.len()),
        ));
    }
    Ok(())
}

/// The refusal of a `.dcm` path where the image's geometry is not known.
fn dicom_needs_geometry(path: &Path) -> Error {
    Error::format(
        path,
        "a DICOM RT Image needs its geometry: write it with clinical::rtimage::write_rt_image",
    )
}

/// Writes a float32 NPY of `shape` atomically, the images' own bytes after its header.
fn write_npy(path: &Path, data: &[f32], shape: &[usize]) -> Result<()> {
    write_atomic_parts(path, &[&npy_header(shape), &f32_le_bytes(data)])
}

/// Writes one image in the format its extension names.
pub fn write_image(path: &Path, data: &[f32], cols: usize, rows: usize) -> Result<()> {
    check_len(data, cols, rows)?;
    let bytes = match ImageFormat::from_path(path)? {
        ImageFormat::Exr => exr_bytes(data, cols, rows)?,
        ImageFormat::Npy => return write_npy(path, data, &[rows, cols]),
        ImageFormat::Png => png_bytes(data, cols, rows, None),
        ImageFormat::Dicom => return Err(dicom_needs_geometry(path)),
    };
    write_atomic(path, &bytes)
}

/// The files a stack of `n` images goes to when its format holds one image per file:
/// `stem_0000.ext`, `stem_0001.ext`, ... beside `path`.
pub fn stack_paths(path: &Path, n: usize) -> Vec<PathBuf> {
    let text = |s: Option<&std::ffi::OsStr>| s.unwrap_or_default().to_string_lossy().to_string();
    let (stem, ext) = (text(path.file_stem()), text(path.extension()));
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
        write_npy(path, images, &[n, rows, cols])?;
        return Ok(vec![path.to_path_buf()]);
    }
    let written = stack_paths(path, n);
    for (p, img) in written.iter().zip(images.chunks(cols * rows)) {
        write_image(p, img, cols, rows)?;
    }
    Ok(written)
}

/// Where a [`StackWriter`] puts its images.
enum StackTarget {
    /// One NPY file, streamed to its temporary file `tmp`.
    Npy { file: std::fs::File, tmp: PathBuf },
    /// One file per image (each written atomically).
    Files(Vec<PathBuf>),
}

/// A stack of `n` images of `cols x rows` written while the later ones are still being
/// rendered: a writer thread takes batches of whole images ([`StackWriter::push`]) and writes
/// exactly what [`write_stack`] (or [`write_image`] for `n == 1`) writes: one NPY file, streamed
/// to its temporary file with each batch flushed to disk as it arrives (`fdatasync`, so that the
/// disk works while the next batch renders) and renamed into place once the last image is in;
/// or one atomic file per image (`NAME_0000.EXT`, ...). An unwritable place fails at
/// [`StackWriter::create`], before any rendering. Dropped unfinished (or after a failed write),
/// it removes the NPY's temporary file: nothing half-written is left in place.
pub struct StackWriter {
    path: PathBuf,
    tx: Option<std::sync::mpsc::SyncSender<Vec<f32>>>,
    worker: Option<std::thread::JoinHandle<Result<Vec<PathBuf>>>>,
    image_len: usize,
    n: usize,
    pushed: usize,
}

impl StackWriter {
    /// At most this many batches wait for the writer (the renderer runs that far ahead).
    const QUEUE: usize = 2;

    /// A writer of `n >= 1` images to `path` (.npy, .exr or .png; a DICOM RT Image needs its
    /// geometry: `clinical::rtimage`).
    pub fn create(path: &Path, n: usize, cols: usize, rows: usize) -> Result<Self> {
        if n == 0 || cols == 0 || rows == 0 {
            return Err(Error::param(
                "images",
                format!("a stack of {n} images of {cols}x{rows} pixels is empty"),
            ));
        }
        let format = ImageFormat::from_path(path)?;
        let target = match format {
            ImageFormat::Dicom => return Err(dicom_needs_geometry(path)),
            ImageFormat::Npy => {
                let tmp = temp_path(path);
                let shape: &[usize] = if n == 1 {
                    &[rows, cols]
                } else {
                    &[n, rows, cols]
                };
                let file = std::fs::File::create(&tmp)
                    .and_then(|mut f| f.write_all(&npy_header(shape)).map(|()| f))
                    .map_err(|e| {
                        let _ = std::fs::remove_file(&tmp);
                        Error::io(path, e)
                    })?;
                StackTarget::Npy { file, tmp }
            }
            _ if n == 1 => StackTarget::Files(vec![path.to_path_buf()]),
            _ => StackTarget::Files(stack_paths(path, n)),
        };
        let (tx, rx) = std::sync::mpsc::sync_channel::<Vec<f32>>(Self::QUEUE);
        let image_len = cols * rows;
        let total = n * image_len;
        let dest = path.to_path_buf();
        let worker = std::thread::Builder::new()
            .name("lfdrr-writer".into())
            .spawn(move || match target {
                StackTarget::Npy { mut file, tmp } => {
                    let res = (|| -> std::io::Result<()> {
                        let mut got = 0;
                        for batch in rx {
                            file.write_all(&f32_le_bytes(&batch))?;
                            file.sync_data()?;
                            got += batch.len();
                        }
                        if got != total {
                            return Err(std::io::Error::other(format!(
                                "unfinished: {got} of {total} values"
                            )));
                        }
                        file.sync_all()?;
                        std::fs::rename(&tmp, &dest)
                    })();
                    match res {
                        Ok(()) => Ok(vec![dest]),
                        Err(e) => {
                            let _ = std::fs::remove_file(&tmp);
                            Err(Error::io(&dest, e))
                        }
                    }
                }
                StackTarget::Files(paths) => {
                    let mut next = paths.iter();
                    for batch in rx {
                        for (img, p) in batch.chunks(image_len).zip(&mut next) {
                            write_image(p, img, cols, rows)?;
                        }
                    }
                    Ok(paths)
                }
            })
            .map_err(|e| Error::io(path, e))?;
        Ok(StackWriter {
            path: path.to_path_buf(),
            tx: Some(tx),
            worker: Some(worker),
            image_len,
            n,
            pushed: 0,
        })
    }

    /// Hands the writer the next whole images (any number, in order). A write that failed
    /// earlier is reported here.
    pub fn push(&mut self, images: Vec<f32>) -> Result<()> {
        let count = images.len() / self.image_len;
        if images.len() % self.image_len != 0 || self.pushed + count > self.n {
            return Err(Error::param(
                "images",
                format!(
                    "{} values after {} of {} images of {} pixels",
                    images.len(),
                    self.pushed,
                    self.n,
                    self.image_len
                ),
            ));
        }
        let sent = self.tx.as_ref().map(|tx| tx.send(images).is_ok());
        if sent != Some(true) {
            // The writer stopped: its error says why.
            self.tx = None;
            let e = self.join().err();
            return Err(e.unwrap_or_else(|| self.gone("the writer stopped")));
        }
        self.pushed += count;
        Ok(())
    }

    /// Waits for the last write and renames the file into place; the paths written.
    pub fn finish(mut self) -> Result<Vec<PathBuf>> {
        if self.pushed != self.n {
            return Err(Error::param(
                "images",
                format!("{} of {} images given", self.pushed, self.n),
            ));
        }
        self.tx = None;
        self.join()
    }

    fn join(&mut self) -> Result<Vec<PathBuf>> {
        match self.worker.take().map(|w| w.join()) {
            Some(Ok(res)) => res,
            Some(Err(_)) => Err(self.gone("the writer thread panicked")),
            None => Err(self.gone("the writer has finished")),
        }
    }

    /// An I/O error on the stack's path: the writer is gone for the reason `why`.
    fn gone(&self, why: &str) -> Error {
        Error::io(&self.path, std::io::Error::other(why))
    }
}

impl Drop for StackWriter {
    /// Unfinished: the writer sees the stack short and removes its temporary file.
    fn drop(&mut self) {
        self.tx = None;
        let _ = self.join();
    }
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
        // Read back by the X-ray reader (exr's own decoder).
        let img = crate::register::xray::read_exr(Path::new("t.exr"), &bytes).unwrap();
        assert_eq!((img.cols, img.rows, img.pixels), (4, 3, data));
    }

    fn scratch(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("lfdrr-out-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    fn names(dir: &Path) -> Vec<String> {
        let mut v: Vec<String> = std::fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    }

    #[test]
    fn a_streamed_stack_is_the_one_written_at_once() {
        let d = scratch("stream");
        let (cols, rows, n) = (5, 3, 7);
        let images: Vec<f32> = (0..n * cols * rows)
            .map(|v| v as f32 * 0.25 - 3.0)
            .collect();
        for ext in ["npy", "png", "exr"] {
            let whole = d.join(format!("whole.{ext}"));
            let streamed = d.join(format!("streamed.{ext}"));
            let want = write_stack(&whole, &images, n, cols, rows).unwrap();
            let mut w = StackWriter::create(&streamed, n, cols, rows).unwrap();
            // Batches of 3, 3 and 1 images.
            for batch in images.chunks(3 * cols * rows) {
                w.push(batch.to_vec()).unwrap();
            }
            let got = w.finish().unwrap();
            assert_eq!(got.len(), want.len(), "{ext}");
            for (a, b) in want.iter().zip(&got) {
                assert_eq!(
                    std::fs::read(a).unwrap(),
                    std::fs::read(b).unwrap(),
                    "{ext}"
                );
            }
            // One image: the path itself, as `write_image` writes it (a 2-D NPY).
            let one = d.join(format!("one.{ext}"));
            let one_whole = d.join(format!("one-whole.{ext}"));
            write_image(&one_whole, &images[..cols * rows], cols, rows).unwrap();
            let mut w = StackWriter::create(&one, 1, cols, rows).unwrap();
            w.push(images[..cols * rows].to_vec()).unwrap();
            assert_eq!(w.finish().unwrap(), vec![one.clone()]);
            assert_eq!(
                std::fs::read(&one).unwrap(),
                std::fs::read(&one_whole).unwrap()
            );
        }
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn an_unfinished_stack_leaves_nothing() {
        let d = scratch("unfinished");
        let path = d.join("stack.npy");
        let mut w = StackWriter::create(&path, 4, 2, 2).unwrap();
        w.push(vec![1.0; 8]).unwrap();
        // Not whole images, and more than the stack holds: refused, nothing sent.
        assert!(w.push(vec![1.0; 3]).is_err());
        assert!(w.push(vec![1.0; 12]).is_err());
        let e = w.finish().unwrap_err();
        assert!(e.to_string().contains("2 of 4 images"), "{e}");
        assert!(names(&d).is_empty(), "{:?}", names(&d));
        // Dropped mid-way (a render failed): no file, no temporary file.
        let mut w = StackWriter::create(&path, 4, 2, 2).unwrap();
        w.push(vec![1.0; 4]).unwrap();
        drop(w);
        assert!(names(&d).is_empty(), "{:?}", names(&d));
        // An unwritable place fails before any image is rendered.
        let e = StackWriter::create(&d.join("missing").join("s.npy"), 2, 2, 2)
            .err()
            .expect("refused");
        assert!(e.to_string().contains("missing"), "{e}");
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn unknown_extension_is_refused() {
        let e = write_image(Path::new("/tmp/x.jpg"), &[0.0], 1, 1).unwrap_err();
        assert!(e.to_string().contains("unknown image format"), "{e}");
    }
}
