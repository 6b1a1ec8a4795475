//! Light-field storage: a Zarr v3 store (DESIGN.md §7) holding a ragged 4-D ray database.
//!
//! A field is a table of windows (one `[offset, u0, v0, nu, nv]` record per st sample, `offset`
//! indexing one flat sample array) and that flat array of samples (f32, f16, or u16 with a
//! per-field scale kept in the attributes). Samples are baked in blocks, block `b` covering the
//! flat range `[start_b, end_b)`; each block is one chunk, so a bake can be killed and resumed.
//!
//! On disk (readable by zarr-python 3):
//! ```text
//! PATH/zarr.json          group; attributes = everything the field depends on, plus
//!                         "format", "lfdrr_version", "sample_type"
//! PATH/samples            [n_blocks, max_block_len] float32|float16|uint16, chunk [1, max_block_len]
//!                         (block b in row b, zero-padded beyond its length)
//! PATH/windows            [n_windows, 5] int64, chunks of 65536 rows
//! PATH/blocks             [n_blocks, 2] int64 ([start, end) per block), chunks of 65536 rows
//! ```
//! Every array uses the codecs bytes(little) + zstd + crc32c, so a damaged chunk is detected.
//!
//! A bake writes into `PATH.partial/`, every file by temp + rename (a kill -9 never leaves a torn
//! file), and [`StoreWriter::finish`] renames it to `PATH` once every block is present.

use std::ffi::OsString;
use std::path::{Path, PathBuf};
use std::str::FromStr;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

use rayon::prelude::*;
use serde_json::{Map, Value};
use zarrs::array::codec::{BytesCodec, Crc32cCodec, ZstdCodec};
use zarrs::array::{data_type, Array, ArrayBuilder, ArrayBytes, CodecOptions, DataType, FillValue};
use zarrs::filesystem::FilesystemStore;
use zarrs::group::GroupBuilder;
use zarrs::storage::byte_range::ByteRangeIterator;
use zarrs::storage::{
    store_set_partial_many, Bytes, MaybeBytesIterator, OffsetBytesIterator, ReadableStorageTraits,
    StorageError, StoreKey, StorePrefix, WritableStorageTraits,
};

use crate::error::{Error, Result};

/// The `"format"` attribute of every light-field store this code writes.
pub const FORMAT: &str = "lfdrr-lightfield-1";
/// The code version pinned in (and required of) every store.
pub const VERSION: &str = env!("CARGO_PKG_VERSION");

/// Rows per chunk of the `windows` and `blocks` tables.
const TABLE_CHUNK_ROWS: u64 = 65536;
/// zstd level: fast, and close to the best ratio on smooth float samples.
const ZSTD_LEVEL: i32 = 3;
/// Suffix of the temp file a write goes through before its rename.
const TMP_SUFFIX: &str = ".lfdrr-tmp";

/// How one sample is stored.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum SampleType {
    F32,
    F16,
    /// Quantized; the per-field scale lives in the attributes.
    U16,
}

impl SampleType {
    /// `"f32"`, `"f16"` or `"u16"`.
    pub fn name(self) -> &'static str {
        match self {
            SampleType::F32 => "f32",
            SampleType::F16 => "f16",
            SampleType::U16 => "u16",
        }
    }

    /// Bytes per sample.
    pub fn bytes(self) -> usize {
        match self {
            SampleType::F32 => 4,
            SampleType::F16 | SampleType::U16 => 2,
        }
    }

    fn data_type(self) -> DataType {
        match self {
            SampleType::F32 => data_type::float32(),
            SampleType::F16 => data_type::float16(),
            SampleType::U16 => data_type::uint16(),
        }
    }
}

impl std::fmt::Display for SampleType {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for SampleType {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "f32" => Ok(SampleType::F32),
            "f16" => Ok(SampleType::F16),
            "u16" => Ok(SampleType::U16),
            _ => Err(Error::param(
                "sample_type",
                format!("`{s}` is not one of f32, f16, u16"),
            )),
        }
    }
}

/// Everything a store is created from; a resume must present the identical layout.
#[derive(Clone, Debug, PartialEq)]
pub struct StoreLayout {
    pub sample_type: SampleType,
    /// `[offset, u0, v0, nu, nv]` per window.
    pub windows: Vec<[i64; 5]>,
    /// Flat sample ranges `[start, end)`, contiguous from 0.
    pub blocks: Vec<(u64, u64)>,
    /// Everything the field depends on (a JSON object). `"format"`, `"lfdrr_version"` and
    /// `"sample_type"` are added by the store.
    pub attributes: Value,
}

/// A finished store, fully decoded.
#[derive(Clone, Debug)]
pub struct StoredField {
    /// The group's attributes, including `"format"`, `"lfdrr_version"` and `"sample_type"`.
    pub attributes: Value,
    pub sample_type: SampleType,
    pub windows: Vec<[i64; 5]>,
    pub blocks: Vec<(u64, u64)>,
    /// Flat little-endian samples, no padding: `total * sample_type.bytes()` bytes.
    pub samples: Vec<u8>,
    /// Size of all files under the store.
    pub bytes_on_disk: u64,
}

/// Writes a store block by block into `PATH.partial/`; see [`StoreWriter::create_or_resume`].
/// `Send + Sync`: blocks may be written from any thread, concurrently.
pub struct StoreWriter {
    path: PathBuf,
    partial: PathBuf,
    overwrite: bool,
    sample_type: SampleType,
    blocks: Vec<(u64, u64)>,
    max_len: u64,
    samples: Array<AtomicFsStore>,
    done: Mutex<Vec<bool>>,
}

impl std::fmt::Debug for StoreWriter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("StoreWriter")
            .field("partial", &self.partial)
            .field("sample_type", &self.sample_type)
            .field("n_blocks", &self.blocks.len())
            .finish_non_exhaustive()
    }
}

impl StoreWriter {
    /// Creates `PATH.partial/`, or resumes it if it holds a bake of the identical layout and
    /// attributes (a different one is refused: delete it). Returns the writer and the blocks
    /// still to write: all for a new store; for a resume, those whose chunk is absent or does
    /// not decode and verify (a corrupt chunk is rewritten). Refuses if `PATH` exists, unless
    /// `overwrite` (then [`finish`](Self::finish) replaces it).
    pub fn create_or_resume(
        path: &Path,
        layout: &StoreLayout,
        overwrite: bool,
    ) -> Result<(StoreWriter, Vec<usize>)> {
        if path.exists() && !overwrite {
            return Err(Error::format(
                path,
                "already exists; remove it or pass overwrite to replace it",
            ));
        }
        let attributes = full_attributes(layout)?;
        let max_len = validate_blocks(&layout.blocks).map_err(|r| Error::param("blocks", r))?;
        let partial = with_suffix(path, ".partial");

        let resumed = partial.exists();
        if !resumed {
            create_partial(path, &partial, layout, &attributes, max_len)?;
        }
        let store = AtomicFsStore::open(&partial)?;
        if resumed {
            check_resume(&partial, &store, layout, &attributes)?;
        }
        let samples = open_array(&store, &partial, "samples")?;
        check_array(
            &samples,
            &partial,
            "samples",
            &layout.sample_type.data_type(),
            &[layout.blocks.len() as u64, max_len],
            &[1, max_len],
        )?;

        let n = layout.blocks.len();
        let done: Vec<bool> = if resumed {
            (0..n)
                .into_par_iter()
                .map(|b| {
                    match decode_block(&samples, &partial, layout.sample_type, &layout.blocks, b) {
                        Ok(found) => found.is_some(),
                        Err(e) => {
                            tracing::warn!("{e}; block {b} will be rewritten");
                            false
                        }
                    }
                })
                .collect()
        } else {
            vec![false; n]
        };
        let todo: Vec<usize> = (0..n).filter(|&b| !done[b]).collect();
        if resumed {
            tracing::info!(
                "{}: resuming, {} of {n} blocks already written",
                partial.display(),
                n - todo.len()
            );
        }
        let writer = StoreWriter {
            path: path.to_path_buf(),
            partial,
            overwrite,
            sample_type: layout.sample_type,
            blocks: layout.blocks.clone(),
            max_len,
            samples,
            done: Mutex::new(done),
        };
        Ok((writer, todo))
    }

    /// The number of blocks in the layout.
    pub fn n_blocks(&self) -> usize {
        self.blocks.len()
    }

    /// Writes block `block`'s samples, little-endian raw bytes of the sample type
    /// (`(end - start) * bytes` long). The chunk lands atomically (temp + rename); writing a
    /// block twice replaces it.
    pub fn write_block(&self, block: usize, bytes: &[u8]) -> Result<()> {
        let &(start, end) = self.blocks.get(block).ok_or_else(|| {
            Error::param(
                "block",
                format!("{block} is out of range ({} blocks)", self.blocks.len()),
            )
        })?;
        let elem = self.sample_type.bytes();
        let len = (end - start) as usize * elem;
        if bytes.len() != len {
            return Err(Error::param(
                "block",
                format!(
                    "block {block} needs {} {} samples ({len} bytes), got {} bytes",
                    end - start,
                    self.sample_type,
                    bytes.len()
                ),
            ));
        }
        let mut chunk = vec![0u8; self.max_len as usize * elem];
        chunk[..len].copy_from_slice(bytes);
        swap_le_ne(&mut chunk, elem);
        store_chunk(
            &self.samples,
            &[block as u64, 0],
            chunk,
            &self.partial,
            "samples",
        )?;
        self.done.lock().unwrap_or_else(|e| e.into_inner())[block] = true;
        Ok(())
    }

    /// Checks every block is present, then renames `PATH.partial` to `PATH` (replacing an old
    /// `PATH` only if `overwrite` was set).
    pub fn finish(self) -> Result<()> {
        let done = self.done.into_inner().unwrap_or_else(|e| e.into_inner());
        let missing: Vec<usize> = (0..done.len())
            .filter(|&b| !done[b] || !chunk_path(&self.partial, "samples", b as u64, 0).is_file())
            .collect();
        if !missing.is_empty() {
            return Err(Error::format(
                &self.partial,
                format!(
                    "cannot finish: {} of {} blocks not written (first: {:?})",
                    missing.len(),
                    done.len(),
                    &missing[..missing.len().min(8)]
                ),
            ));
        }
        sweep_tmp(&self.partial);
        if self.path.exists() {
            if !self.overwrite {
                return Err(Error::format(
                    &self.path,
                    "appeared during the bake; not replaced (remove it or pass overwrite)",
                ));
            }
            // Move the old store aside first, so that a failure never loses both.
            let old = with_suffix(&self.path, &format!(".old-{}", std::process::id()));
            std::fs::rename(&self.path, &old).map_err(|e| Error::io(&self.path, e))?;
            std::fs::rename(&self.partial, &self.path).map_err(|e| Error::io(&self.partial, e))?;
            std::fs::remove_dir_all(&old).map_err(|e| Error::io(&old, e))?;
        } else {
            std::fs::rename(&self.partial, &self.path).map_err(|e| Error::io(&self.partial, e))?;
        }
        sync_parent(&self.path);
        Ok(())
    }
}

/// Opens a finished store: checks its format and code version, decodes every chunk (a damaged
/// one is an error naming its file) and returns everything.
pub fn open(path: &Path) -> Result<StoredField> {
    let attributes = read_attributes(path)?;
    let map = attributes
        .as_object()
        .expect("read_attributes returns an object");
    let sample_type: SampleType = match map.get("sample_type").and_then(Value::as_str) {
        Some(s) => s.parse().map_err(|_| {
            Error::format(path.join("zarr.json"), format!("unknown sample_type `{s}`"))
        })?,
        None => {
            return Err(Error::format(
                path.join("zarr.json"),
                "attribute `sample_type` missing",
            ))
        }
    };
    let store = AtomicFsStore::open(path)?;

    let blocks_i = read_table::<2>(&store, path, "blocks")?;
    if blocks_i.iter().any(|r| r[0] < 0 || r[1] < 0) {
        return Err(Error::format(path.join("blocks"), "negative block bound"));
    }
    let blocks: Vec<(u64, u64)> = blocks_i
        .iter()
        .map(|&[s, e]| (s as u64, e as u64))
        .collect();
    let max_len = validate_blocks(&blocks).map_err(|r| Error::format(path.join("blocks"), r))?;
    let windows = read_table::<5>(&store, path, "windows")?;

    let samples = open_array(&store, path, "samples")?;
    check_array(
        &samples,
        path,
        "samples",
        &sample_type.data_type(),
        &[blocks.len() as u64, max_len],
        &[1, max_len],
    )?;
    let total = blocks.last().map_or(0, |b| b.1);
    let elem = sample_type.bytes();
    let too_big = || Error::format(path.join("blocks"), format!("{total} samples do not fit"));
    let n_bytes = usize::try_from(total)
        .ok()
        .and_then(|t| t.checked_mul(elem))
        .ok_or_else(too_big)?;
    let mut out = Vec::new();
    out.try_reserve_exact(n_bytes).map_err(|_| too_big())?;
    out.resize(n_bytes, 0u8);

    // One disjoint output slice per block, filled in parallel.
    let mut slices = Vec::with_capacity(blocks.len());
    let mut rest = out.as_mut_slice();
    for &(s, e) in &blocks {
        let (head, tail) = rest.split_at_mut((e - s) as usize * elem);
        slices.push(head);
        rest = tail;
    }
    slices
        .into_par_iter()
        .enumerate()
        .try_for_each(|(b, dst)| -> Result<()> {
            match decode_block(&samples, path, sample_type, &blocks, b)? {
                Some(bytes) => {
                    dst.copy_from_slice(&bytes);
                    Ok(())
                }
                None => Err(Error::format(
                    chunk_path(path, "samples", b as u64, 0),
                    format!("chunk of block {b} is missing"),
                )),
            }
        })?;

    Ok(StoredField {
        attributes,
        sample_type,
        windows,
        blocks,
        samples: out,
        bytes_on_disk: dir_size(path),
    })
}

/// Reads only the group attributes of a finished store (checking format and version), e.g. to
/// compare the CT hash before loading any samples.
pub fn read_attributes(path: &Path) -> Result<Value> {
    if !path.is_dir() {
        return Err(Error::format(
            path,
            "no light-field store here (not a directory)",
        ));
    }
    let attributes = read_group_attributes(path)?;
    let meta = path.join("zarr.json");
    let map = attributes.as_object().expect("an object");
    match map.get("format").and_then(Value::as_str) {
        Some(FORMAT) => {}
        Some(other) => {
            return Err(Error::format(
                &meta,
                format!("format `{other}` is not `{FORMAT}`: not an lfdrr light field"),
            ))
        }
        None => {
            return Err(Error::format(
                &meta,
                "no `format` attribute: not an lfdrr light field",
            ))
        }
    }
    match map.get("lfdrr_version").and_then(Value::as_str) {
        Some(VERSION) => Ok(attributes),
        Some(other) => Err(Error::format(
            &meta,
            format!("baked by lfdrr {other}, this is {VERSION}: re-bake"),
        )),
        None => Err(Error::format(
            &meta,
            format!("no `lfdrr_version` attribute; this is {VERSION}: re-bake"),
        )),
    }
}

// ---------------------------------------------------------------------------------------------
// Creation and resume

/// The caller's attributes plus the store's own keys.
fn full_attributes(layout: &StoreLayout) -> Result<Map<String, Value>> {
    let mut map = match &layout.attributes {
        Value::Object(m) => m.clone(),
        Value::Null => Map::new(),
        _ => return Err(Error::param("attributes", "must be a JSON object")),
    };
    if let Some(st) = map.get("sample_type") {
        if st.as_str() != Some(layout.sample_type.name()) {
            return Err(Error::param(
                "attributes",
                format!(
                    "sample_type {st} contradicts the layout's {}",
                    layout.sample_type
                ),
            ));
        }
    }
    map.insert("format".into(), FORMAT.into());
    map.insert("lfdrr_version".into(), VERSION.into());
    map.insert("sample_type".into(), layout.sample_type.name().into());
    Ok(map)
}

/// Checks the blocks are contiguous from 0 and returns the chunk length (the longest, >= 1).
fn validate_blocks(blocks: &[(u64, u64)]) -> Result<u64, String> {
    let mut expect = 0u64;
    let mut max_len = 1u64;
    for (b, &(s, e)) in blocks.iter().enumerate() {
        if s != expect || e < s {
            return Err(format!(
                "block {b} is [{s}, {e}), expected a range starting at {expect}"
            ));
        }
        max_len = max_len.max(e - s);
        expect = e;
    }
    Ok(max_len)
}

/// Writes a complete, empty store into a scratch folder and renames it to `partial`, so that
/// `partial` only ever exists fully initialized.
fn create_partial(
    path: &Path,
    partial: &Path,
    layout: &StoreLayout,
    attributes: &Map<String, Value>,
    max_len: u64,
) -> Result<()> {
    remove_stale_init_dirs(partial);
    let init = with_suffix(partial, &format!(".init-{}", std::process::id()));
    if init.exists() {
        std::fs::remove_dir_all(&init).map_err(|e| Error::io(&init, e))?;
    }
    if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent).map_err(|e| Error::io(parent, e))?;
    }
    std::fs::create_dir(&init).map_err(|e| Error::io(&init, e))?;
    let store = AtomicFsStore::open(&init)?;
    let n_blocks = layout.blocks.len() as u64;

    let samples = build_array(
        &store,
        &init,
        "samples",
        vec![n_blocks, max_len],
        vec![1, max_len],
        layout.sample_type.data_type(),
        layout.sample_type.bytes(),
        ["block", "sample"],
    )?;
    samples
        .store_metadata()
        .map_err(|e| Error::format(init.join("samples/zarr.json"), e.to_string()))?;

    let windows: Vec<i64> = layout.windows.iter().flatten().copied().collect();
    write_table::<5>(&store, &init, "windows", &windows, ["window", "field"])?;
    let blocks: Vec<i64> = layout
        .blocks
        .iter()
        .flat_map(|&(s, e)| [s as i64, e as i64])
        .collect();
    write_table::<2>(&store, &init, "blocks", &blocks, ["block", "range"])?;

    // The group's zarr.json last: the mark of a complete initialization.
    GroupBuilder::new()
        .attributes(attributes.clone())
        .build(Arc::new(store), "/")
        .map_err(|e| Error::format(init.join("zarr.json"), e.to_string()))?
        .store_metadata()
        .map_err(|e| Error::format(init.join("zarr.json"), e.to_string()))?;
    std::fs::rename(&init, partial).map_err(|e| Error::io(partial, e))?;
    sync_parent(partial);
    Ok(())
}

/// A resume must find the identical attributes, windows and blocks.
fn check_resume(
    partial: &Path,
    store: &AtomicFsStore,
    layout: &StoreLayout,
    attributes: &Map<String, Value>,
) -> Result<()> {
    let refuse = |what: String| {
        Error::format(
            partial,
            format!(
                "an interrupted bake with different {what} is here; delete it to start over \
                 (rm -r '{}')",
                partial.display()
            ),
        )
    };
    let found = read_group_attributes(partial)
        .map_err(|e| refuse(format!("or unreadable metadata ({e})")))?;
    let found = found.as_object().expect("an object");
    if found != attributes {
        let mut keys: Vec<&String> = attributes
            .keys()
            .chain(found.keys())
            .filter(|k| attributes.get(*k) != found.get(*k))
            .collect();
        keys.sort();
        keys.dedup();
        return Err(refuse(format!("settings (attributes {keys:?})")));
    }
    let windows = read_table::<5>(store, partial, "windows")
        .map_err(|e| refuse(format!("or unreadable windows ({e})")))?;
    if windows != layout.windows {
        return Err(refuse("windows".into()));
    }
    let blocks = read_table::<2>(store, partial, "blocks")
        .map_err(|e| refuse(format!("or unreadable blocks ({e})")))?;
    let same_blocks = blocks.len() == layout.blocks.len()
        && blocks
            .iter()
            .zip(&layout.blocks)
            .all(|(a, b)| a[0] == b.0 as i64 && a[1] == b.1 as i64);
    if !same_blocks {
        return Err(refuse("blocks".into()));
    }
    Ok(())
}

/// Leftovers of initializations killed midway (`PATH.partial.init-<pid>`): never a real store.
fn remove_stale_init_dirs(partial: &Path) {
    let (Some(dir), Some(name)) = (partial.parent(), partial.file_name()) else {
        return;
    };
    let dir = if dir.as_os_str().is_empty() {
        Path::new(".")
    } else {
        dir
    };
    let prefix = format!("{}.init-", name.to_string_lossy());
    if let Ok(entries) = std::fs::read_dir(dir) {
        for entry in entries.flatten() {
            if entry.file_name().to_string_lossy().starts_with(&prefix) {
                let _ = std::fs::remove_dir_all(entry.path());
            }
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Arrays

fn codec_options() -> CodecOptions {
    // Every chunk is written, even all-zero ones: presence marks a block as done.
    CodecOptions::default().with_store_empty_chunks(true)
}

#[allow(clippy::too_many_arguments)]
fn build_array(
    store: &AtomicFsStore,
    root: &Path,
    name: &str,
    shape: Vec<u64>,
    chunk: Vec<u64>,
    dtype: DataType,
    elem: usize,
    dims: [&str; 2],
) -> Result<Array<AtomicFsStore>> {
    ArrayBuilder::new(shape, chunk, dtype, FillValue::new(vec![0u8; elem]))
        .array_to_bytes_codec(Arc::new(BytesCodec::little()))
        .bytes_to_bytes_codecs(vec![
            Arc::new(ZstdCodec::new(ZSTD_LEVEL, false)),
            Arc::new(Crc32cCodec::new()),
        ])
        .dimension_names(Some(dims))
        .build(Arc::new(store.clone()), &format!("/{name}"))
        .map_err(|e| Error::format(root.join(name), e.to_string()))
}

fn open_array(store: &AtomicFsStore, root: &Path, name: &str) -> Result<Array<AtomicFsStore>> {
    Array::open(Arc::new(store.clone()), &format!("/{name}")).map_err(|e| {
        Error::format(
            root.join(name).join("zarr.json"),
            format!("cannot open array `{name}`: {e}"),
        )
    })
}

/// Refuses an array whose type, shape or chunking is not what this code writes (which also
/// bounds the memory a chunk can take).
fn check_array(
    array: &Array<AtomicFsStore>,
    root: &Path,
    name: &str,
    dtype: &DataType,
    shape: &[u64],
    chunk: &[u64],
) -> Result<()> {
    let found_chunk: Option<Vec<u64>> = array
        .chunk_grid()
        .chunk_shape(&vec![0; shape.len()])
        .ok()
        .flatten()
        .map(|c| c.iter().map(|d| d.get()).collect());
    if array.data_type() != dtype || array.shape() != shape || found_chunk.as_deref() != Some(chunk)
    {
        return Err(Error::format(
            root.join(name).join("zarr.json"),
            format!(
                "array `{name}` is {} {:?} in chunks {:?}, expected {} {shape:?} in chunks {chunk:?}",
                array.data_type(),
                array.shape(),
                found_chunk,
                dtype
            ),
        ));
    }
    Ok(())
}

fn store_chunk(
    array: &Array<AtomicFsStore>,
    indices: &[u64],
    ne_bytes: Vec<u8>,
    root: &Path,
    name: &str,
) -> Result<()> {
    array
        .store_chunk_opt(indices, ArrayBytes::new_flen(ne_bytes), &codec_options())
        .map_err(|e| {
            Error::format(
                chunk_path(root, name, indices[0], indices[1]),
                format!("cannot write chunk: {e}"),
            )
        })
}

/// Decodes one chunk to native-endian bytes: `None` if absent, an error naming the file if it
/// fails crc32c / zstd / size.
fn retrieve_chunk(
    array: &Array<AtomicFsStore>,
    indices: &[u64],
    root: &Path,
    name: &str,
) -> Result<Option<Vec<u8>>> {
    let path = || chunk_path(root, name, indices[0], indices[1]);
    let bytes = array
        .retrieve_chunk_if_exists_opt::<ArrayBytes<'static>>(indices, &CodecOptions::default())
        .map_err(|e| Error::format(path(), format!("damaged chunk: {e}")))?;
    match bytes {
        None => Ok(None),
        Some(b) => b
            .into_fixed()
            .map(|b| Some(b.into_owned()))
            .map_err(|e| Error::format(path(), e.to_string())),
    }
}

/// Block `b` as little-endian bytes without its padding (checked to be zero).
fn decode_block(
    samples: &Array<AtomicFsStore>,
    root: &Path,
    sample_type: SampleType,
    blocks: &[(u64, u64)],
    b: usize,
) -> Result<Option<Vec<u8>>> {
    let Some(mut bytes) = retrieve_chunk(samples, &[b as u64, 0], root, "samples")? else {
        return Ok(None);
    };
    let (s, e) = blocks[b];
    let len = (e - s) as usize * sample_type.bytes();
    if bytes.len() < len || bytes[len..].iter().any(|&x| x != 0) {
        return Err(Error::format(
            chunk_path(root, "samples", b as u64, 0),
            format!("chunk does not match block {b} [{s}, {e})"),
        ));
    }
    bytes.truncate(len);
    swap_le_ne(&mut bytes, sample_type.bytes());
    Ok(Some(bytes))
}

/// Writes an `[n, W]` int64 table in chunks of [`TABLE_CHUNK_ROWS`] rows.
fn write_table<const W: usize>(
    store: &AtomicFsStore,
    root: &Path,
    name: &str,
    flat: &[i64],
    dims: [&str; 2],
) -> Result<()> {
    let rows = (flat.len() / W) as u64;
    let array = build_array(
        store,
        root,
        name,
        vec![rows, W as u64],
        vec![TABLE_CHUNK_ROWS, W as u64],
        data_type::int64(),
        8,
        dims,
    )?;
    array
        .store_metadata()
        .map_err(|e| Error::format(root.join(name).join("zarr.json"), e.to_string()))?;
    let per_chunk = TABLE_CHUNK_ROWS as usize * W;
    for (c, rows) in flat.chunks(per_chunk).enumerate() {
        let mut ne = Vec::with_capacity(per_chunk * 8);
        for v in rows {
            ne.extend_from_slice(&v.to_ne_bytes());
        }
        ne.resize(per_chunk * 8, 0);
        store_chunk(&array, &[c as u64, 0], ne, root, name)?;
    }
    Ok(())
}

/// Reads an `[n, W]` int64 table written by [`write_table`].
fn read_table<const W: usize>(
    store: &AtomicFsStore,
    root: &Path,
    name: &str,
) -> Result<Vec<[i64; W]>> {
    let array = open_array(store, root, name)?;
    let rows = array.shape().first().copied().unwrap_or(0);
    check_array(
        &array,
        root,
        name,
        &data_type::int64(),
        &[rows, W as u64],
        &[TABLE_CHUNK_ROWS, W as u64],
    )?;
    let mut out = Vec::new();
    out.try_reserve_exact(rows as usize).map_err(|_| {
        Error::format(
            root.join(name).join("zarr.json"),
            format!("{rows} rows do not fit"),
        )
    })?;
    for c in 0..rows.div_ceil(TABLE_CHUNK_ROWS) {
        let bytes = retrieve_chunk(&array, &[c, 0], root, name)?
            .ok_or_else(|| Error::format(chunk_path(root, name, c, 0), "chunk is missing"))?;
        let keep = (rows - c * TABLE_CHUNK_ROWS).min(TABLE_CHUNK_ROWS) as usize;
        for row in bytes.chunks_exact(8 * W).take(keep) {
            let mut r = [0i64; W];
            for (v, b) in r.iter_mut().zip(row.chunks_exact(8)) {
                *v = i64::from_ne_bytes(b.try_into().expect("8 bytes"));
            }
            out.push(r);
        }
    }
    Ok(out)
}

// ---------------------------------------------------------------------------------------------
// Files

/// A filesystem store whose every write goes through a temp file and a rename: a reader, or a
/// resume after kill -9, sees the old file or the new one, never a torn one.
#[derive(Clone)]
struct AtomicFsStore {
    inner: Arc<FilesystemStore>,
}

impl AtomicFsStore {
    fn open(root: &Path) -> Result<Self> {
        let inner = FilesystemStore::new(root)
            .map_err(|e| Error::format(root, format!("cannot open as a store: {e}")))?;
        Ok(Self {
            inner: Arc::new(inner),
        })
    }
}

impl ReadableStorageTraits for AtomicFsStore {
    fn get_partial_many<'a>(
        &'a self,
        key: &StoreKey,
        byte_ranges: ByteRangeIterator<'a>,
    ) -> Result<MaybeBytesIterator<'a>, StorageError> {
        self.inner.get_partial_many(key, byte_ranges)
    }
    fn size_key(&self, key: &StoreKey) -> Result<Option<u64>, StorageError> {
        self.inner.size_key(key)
    }
    fn supports_get_partial(&self) -> bool {
        self.inner.supports_get_partial()
    }
}

impl WritableStorageTraits for AtomicFsStore {
    fn set(&self, key: &StoreKey, value: Bytes) -> Result<(), StorageError> {
        atomic_write(&self.inner.key_to_fspath(key), &value)?;
        Ok(())
    }
    fn set_partial_many(
        &self,
        key: &StoreKey,
        offset_values: OffsetBytesIterator,
    ) -> Result<(), StorageError> {
        // Read, patch, and replace whole (atomically, through `set`).
        store_set_partial_many(self, key, offset_values)
    }
    fn erase(&self, key: &StoreKey) -> Result<(), StorageError> {
        self.inner.erase(key)
    }
    fn erase_prefix(&self, prefix: &StorePrefix) -> Result<(), StorageError> {
        self.inner.erase_prefix(prefix)
    }
    fn supports_set_partial(&self) -> bool {
        false
    }
}

/// Writes `bytes` to `path` through a unique `path.<pid>-<n>.lfdrr-tmp` in the same folder: write, fsync,
/// rename.
fn atomic_write(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    use std::io::Write;
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent)?;
    }
    static NEXT: AtomicU64 = AtomicU64::new(0);
    let n = NEXT.fetch_add(1, Ordering::Relaxed);
    let tmp = with_suffix(path, &format!(".{}-{n}{TMP_SUFFIX}", std::process::id()));
    let result = (|| {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

/// Removes temp files left by writes killed before their rename.
fn sweep_tmp(dir: &Path) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for entry in entries.flatten() {
        let p = entry.path();
        match entry.file_type() {
            Ok(t) if t.is_dir() => sweep_tmp(&p),
            Ok(_) if entry.file_name().to_string_lossy().ends_with(TMP_SUFFIX) => {
                let _ = std::fs::remove_file(&p);
            }
            _ => {}
        }
    }
}

/// Makes a rename durable (best effort: not every filesystem allows syncing a folder).
fn sync_parent(path: &Path) {
    if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
        if let Ok(d) = std::fs::File::open(parent) {
            let _ = d.sync_all();
        }
    }
}

/// The group attributes from `root/zarr.json`, parsed here for errors that name the file.
fn read_group_attributes(root: &Path) -> Result<Value> {
    let meta = root.join("zarr.json");
    let text = std::fs::read(&meta).map_err(|e| Error::io(&meta, e))?;
    let json: Value = serde_json::from_slice(&text)
        .map_err(|e| Error::format(&meta, format!("malformed zarr.json: {e}")))?;
    if json.get("zarr_format").and_then(Value::as_u64) != Some(3)
        || json.get("node_type").and_then(Value::as_str) != Some("group")
    {
        return Err(Error::format(&meta, "not a Zarr v3 group"));
    }
    match json.get("attributes") {
        Some(Value::Object(m)) => Ok(Value::Object(m.clone())),
        None => Ok(Value::Object(Map::new())),
        Some(_) => Err(Error::format(&meta, "`attributes` is not an object")),
    }
}

/// The file of chunk `[i, j]` of array `name` (default chunk key encoding, `/` separator).
fn chunk_path(root: &Path, name: &str, i: u64, j: u64) -> PathBuf {
    root.join(name)
        .join("c")
        .join(i.to_string())
        .join(j.to_string())
}

fn with_suffix(path: &Path, suffix: &str) -> PathBuf {
    let mut s = OsString::from(path.as_os_str());
    s.push(suffix);
    PathBuf::from(s)
}

fn dir_size(dir: &Path) -> u64 {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return 0;
    };
    entries
        .flatten()
        .map(|e| match e.file_type() {
            Ok(t) if t.is_dir() => dir_size(&e.path()),
            Ok(_) => e.metadata().map_or(0, |m| m.len()),
            Err(_) => 0,
        })
        .sum()
}

/// Little-endian <-> native byte order, in place (a no-op on little-endian machines).
fn swap_le_ne(bytes: &mut [u8], elem: usize) {
    if cfg!(target_endian = "big") {
        for e in bytes.chunks_exact_mut(elem) {
            e.reverse();
        }
    }
}
