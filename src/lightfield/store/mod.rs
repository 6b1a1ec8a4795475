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
//!                         "format", "lfdrr_version", "sample_type", "attributes_digest"
//! PATH/samples            [n_blocks, max_block_len] float32|float16|uint16, chunk [1, max_block_len]
//!                         (block b in row b, zero-padded beyond its length)
//! PATH/windows            [n_windows, 5] int64, chunks of 65536 rows
//! PATH/blocks             [n_blocks, 2] int64 ([start, end) per block), chunks of 65536 rows
//! PATH/digests            [n_blocks, 1] int64: block_digest(b, samples of b), as u64 bits
//! ```
//! Every array uses the codecs bytes(little) + zstd + crc32c, so a damaged chunk is detected;
//! the per-block digests, written by [`StoreWriter::finish`] and checked by [`open`], bind each
//! chunk to its block, so that a valid chunk copied over another one is refused too.
//!
//! A bake writes into `PATH.partial/`, every file by temp + rename (a kill -9 never leaves a torn
//! file), and [`StoreWriter::finish`] renames it to `PATH` once every block is present.
//!
//! This module owns the public types shared by both directions ([`SampleType`], [`StoreLayout`])
//! and the on-disk constants; the work is split by direction:
//! - `atomic`: the filesystem store whose every write is temp + fsync + rename, and the other
//!   file-level helpers (temp sweeping, folder sync, path suffixes);
//! - `writer`: [`StoreWriter`] (create, resume, write blocks, finish) and the array/table writers;
//! - `reader`: [`open`], [`read_attributes`], [`StoredField`], and the decoding and verification
//!   of arrays, tables and chunks (also used by a resume to check what is already on disk).

mod atomic;
pub(crate) use atomic::AtomicFsStore;
mod dir;
mod reader;
mod writer;

use std::path::{Path, PathBuf};
use std::str::FromStr;

use serde_json::Value;
use zarrs::array::{data_type, DataType};

use crate::error::{Error, Result};

pub use dir::{is_object_url, S3_SCHEME};
pub use reader::{open, read_attributes, StoredField};
pub use writer::{FinishReport, StoreWriter};

/// Whether something is at the store location `path` (a folder, or an object store's prefix
/// holding a store's `zarr.json`); an `s3://` location this build cannot reach is an error.
pub fn exists(path: &Path) -> Result<bool> {
    dir::Dir::of(path)?.exists()
}

/// Formats this lfdrr recognises but does not read, and why (each is refused by name).
pub const RETIRED_FORMATS: [(&str, &str); 1] = [(
    "lfdrr-lightfield-1",
    "written before stores recorded a digest per block and the layout's math version",
)];

/// The most samples (and table rows) a store may hold: what the renderers bind
/// ([`MAX_PAGES`](crate::lightfield::render::MAX_PAGES) pages of
/// [`PAGE_SAMPLES`](crate::lightfield::layout::PAGE_SAMPLES)). A table that claims more is refused
/// before anything is allocated for it; a bake of more is refused before it starts.
pub const MAX_SAMPLES: u64 =
    crate::lightfield::render::MAX_PAGES * crate::lightfield::layout::PAGE_SAMPLES;

/// Attributes a user may add or change by hand (the service's own error estimate); every other
/// attribute is bound to the samples by `attributes_digest`.
pub const UNBOUND_ATTRIBUTES: [&str; 2] = ["attributes_digest", "error_estimate"];

/// The digest of the attributes a field's samples were baked for (all but
/// [`UNBOUND_ATTRIBUTES`]): xxh3-64 of their canonical JSON (keys sorted at every level), as 16
/// hex digits. Written at bake time as `attributes_digest`, checked by [`read_attributes`]: an
/// attribute edited after the bake (a plane moved, a step, the space, the CT hash) is refused,
/// even one that leaves the stored windows as they are.
pub fn attributes_digest(attributes: &serde_json::Map<String, Value>) -> String {
    fn canonical(v: &Value, out: &mut String) {
        match v {
            Value::Object(m) => {
                let mut keys: Vec<&String> = m.keys().collect();
                keys.sort();
                out.push('{');
                for (i, k) in keys.into_iter().enumerate() {
                    if i > 0 {
                        out.push(',');
                    }
                    out.push_str(&Value::String(k.clone()).to_string());
                    out.push(':');
                    canonical(&m[k], out);
                }
                out.push('}');
            }
            Value::Array(a) => {
                out.push('[');
                for (i, x) in a.iter().enumerate() {
                    if i > 0 {
                        out.push(',');
                    }
                    canonical(x, out);
                }
                out.push(']');
            }
            other => out.push_str(&other.to_string()),
        }
    }
    let bound: serde_json::Map<String, Value> = attributes
        .iter()
        .filter(|(k, _)| !UNBOUND_ATTRIBUTES.contains(&k.as_str()))
        .map(|(k, v)| (k.clone(), v.clone()))
        .collect();
    let mut text = String::new();
    canonical(&Value::Object(bound), &mut text);
    format!("{:016x}", xxhash_rust::xxh3::xxh3_64(text.as_bytes()))
}

/// The keys whose values differ between two attribute maps (present in one only, or
/// different), sorted: what a refusal names.
pub(crate) fn differing_keys<'a>(
    a: &'a serde_json::Map<String, Value>,
    b: &'a serde_json::Map<String, Value>,
) -> Vec<&'a String> {
    let mut keys: Vec<&String> = a
        .keys()
        .chain(b.keys())
        .filter(|k| a.get(*k) != b.get(*k))
        .collect();
    keys.sort();
    keys.dedup();
    keys
}

/// The digest that binds a block's samples to its place in the store: xxh3-64 of the block's
/// index (u64, little-endian) followed by its samples (little-endian bytes, no padding).
/// Recorded at bake time in the `digests` table, checked on open: a chunk copied over another
/// block's, or edited, is refused (the chunk's crc32c only catches damage within a chunk).
pub fn block_digest(block: usize, samples_le: &[u8]) -> u64 {
    let mut h = xxhash_rust::xxh3::Xxh3::new();
    h.update(&(block as u64).to_le_bytes());
    h.update(samples_le);
    h.digest()
}

/// The `"format"` attribute of every light-field store this code writes.
pub const FORMAT: &str = "lfdrr-lightfield-2";
/// The code version pinned in (and required of) every store.
pub const VERSION: &str = env!("CARGO_PKG_VERSION");

/// Rows per chunk of the `windows` and `blocks` tables.
const TABLE_CHUNK_ROWS: u64 = 65536;
/// zstd level: fast, and close to the best ratio on smooth float samples.
const ZSTD_LEVEL: i32 = 3;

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

crate::display_by_name!(SampleType);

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

/// What a bake does with what it finds at its output `PATH`.
///
/// Every mode continues an interrupted bake of the same settings (`PATH.partial`); they differ
/// in what they do with a finished store at `PATH` and with a `PATH.partial` of other settings.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum StoreMode {
    /// A new store: a finished one at `PATH` is refused, as is a partial of other settings.
    #[default]
    Create,
    /// As `Create`, but a finished store of the same settings at `PATH` is kept as it is
    /// (nothing is baked); one of other settings is refused, naming what differs.
    Resume,
    /// Replaces a finished store at `PATH` once the new one is complete, and starts over from
    /// a partial of other settings.
    Overwrite,
}

crate::words!(StoreMode as "mode" {
    Create => "create",
    Resume => "resume",
    Overwrite => "overwrite",
});

/// One share of a bake run by several processes into one store (`--shard I/N`): shard `index`
/// (1-based) of `count` bakes the blocks `b` with `b % count == index - 1`, interleaved so that
/// every shard gets blocks from the whole lattice. Shards create the store together (whichever
/// comes first; every attribute pinned, so that a shard of another bake is refused), write only
/// their blocks and leave the store unfinished: [`StoreWriter::finish_partial`] (`lfdrr bake
/// --finish`) finishes it once every block is there.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Shard {
    /// 1-based.
    pub index: usize,
    pub count: usize,
}

impl Shard {
    /// Shard `index` (1-based) of `count`; refused unless `1 <= index <= count`.
    pub fn new(index: usize, count: usize) -> Result<Self> {
        if count == 0 || index == 0 || index > count {
            return Err(Error::param(
                "shard",
                format!("{index}/{count}: give I/N with 1 <= I <= N"),
            ));
        }
        Ok(Shard { index, count })
    }

    /// Whether block `b` is this shard's.
    pub fn owns(self, b: usize) -> bool {
        b % self.count == self.index - 1
    }
}

impl std::fmt::Display for Shard {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

impl FromStr for Shard {
    type Err = Error;
    /// `I/N`, e.g. `2/4`.
    fn from_str(s: &str) -> Result<Self> {
        let bad = || Error::param("shard", format!("`{s}` is not I/N (e.g. 2/4)"));
        let (i, n) = s.split_once('/').ok_or_else(bad)?;
        let i: usize = i.trim().parse().map_err(|_| bad())?;
        let n: usize = n.trim().parse().map_err(|_| bad())?;
        Shard::new(i, n)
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

/// The file of chunk `[i, j]` of array `name` (default chunk key encoding, `/` separator).
fn chunk_path(root: &Path, name: &str, i: u64, j: u64) -> PathBuf {
    root.join(chunk_key(name, i, j))
}

/// The key of chunk `[i, j]` of array `name` under the store's root.
fn chunk_key(name: &str, i: u64, j: u64) -> String {
    format!("{name}/c/{i}/{j}")
}

/// Little-endian <-> native byte order, in place (a no-op on little-endian machines).
fn swap_le_ne(bytes: &mut [u8], elem: usize) {
    if cfg!(target_endian = "big") {
        for e in bytes.chunks_exact_mut(elem) {
            e.reverse();
        }
    }
}
