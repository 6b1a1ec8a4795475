//! Reading a finished store: [`open`] (everything, decoded and verified), [`read_attributes`]
//! (only the group attributes, checked for format and code version) and [`StoredField`]; plus the
//! decoding and verification shared with a resume ([`open_array`], [`check_array`],
//! [`decode_block`], [`read_table`], [`read_group_attributes`]): every damaged, missing or
//! unexpected array, table or chunk is an error naming its file.

use std::path::Path;

use rayon::prelude::*;
use serde_json::{Map, Value};
use zarrs::array::{data_type, Array, ArrayBytes, CodecOptions, DataType};

use super::dir::{Dir, Storage, StoredArray};
use super::{
    attributes_digest, block_digest, chunk_path, swap_le_ne, validate_blocks, SampleType, FORMAT,
    MAX_SAMPLES, RETIRED_FORMATS, TABLE_CHUNK_ROWS, VERSION,
};
use crate::error::{Error, Result};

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

/// A store's block table: each block's sample range, the longest block, the samples in all.
type BlockTable = (Vec<(u64, u64)>, u64, u64);

/// The store's block table; refused when negative, unordered or beyond what a light field
/// holds.
fn read_blocks(
    store: &std::sync::Arc<dyn zarrs::storage::ReadableWritableStorageTraits>,
    path: &Path,
) -> Result<BlockTable> {
    let blocks_i = read_table::<2>(store, path, "blocks")?;
    if blocks_i.iter().any(|r| r[0] < 0 || r[1] < 0) {
        return Err(Error::format(path.join("blocks"), "negative block bound"));
    }
    let blocks: Vec<(u64, u64)> = blocks_i
        .iter()
        .map(|&[s, e]| (s as u64, e as u64))
        .collect();
    let max_len = validate_blocks(&blocks).map_err(|r| Error::format(path.join("blocks"), r))?;
    let total = blocks.last().map_or(0, |b| b.1);
    if total > MAX_SAMPLES {
        return Err(Error::format(
            path.join("blocks"),
            format!(
                "the blocks claim {total} samples; a light field holds at most {MAX_SAMPLES} \
                 (what the renderers bind): refused before allocating them"
            ),
        ));
    }
    Ok((blocks, max_len, total))
}

/// Block `b`'s bytes, decoded and checked against the digest recorded when it was baked.
fn verified_block(
    samples: &zarrs::array::Array<dyn zarrs::storage::ReadableWritableStorageTraits>,
    path: &Path,
    sample_type: SampleType,
    blocks: &[(u64, u64)],
    digests: &[[i64; 1]],
    b: usize,
) -> Result<Vec<u8>> {
    let Some(bytes) = decode_block(samples, path, sample_type, blocks, b)? else {
        return Err(Error::format(
            chunk_path(path, "samples", b as u64, 0),
            format!("chunk of block {b} is missing"),
        ));
    };
    let recorded = u64::from_ne_bytes(digests[b][0].to_ne_bytes());
    if block_digest(b, &bytes) != recorded {
        return Err(Error::format(
            chunk_path(path, "samples", b as u64, 0),
            format!(
                "block {b}: its samples do not match the digest recorded when it was baked (a \
                 chunk copied from another block, or edited); re-bake the field"
            ),
        ));
    }
    Ok(bytes)
}

/// Opens a finished store: checks its format and code version, decodes every chunk (a damaged
/// one is an error naming its file) and returns everything.
pub fn open(path: &Path) -> Result<StoredField> {
    let attributes = read_attributes(path)?;
    let map = attributes
        .as_object()
        .expect("read_attributes returns an object");
    let zarr_json = path.join("zarr.json");
    let sample_type: SampleType = match map.get("sample_type").and_then(Value::as_str) {
        Some(s) => s
            .parse()
            .map_err(|_| Error::format(&zarr_json, format!("unknown sample_type `{s}`")))?,
        None => return Err(Error::format(&zarr_json, "attribute `sample_type` missing")),
    };
    let dir = Dir::of(path)?;
    let store = dir.storage()?;

    let (blocks, max_len, total) = read_blocks(&store, path)?;
    let windows = read_table::<5>(&store, path, "windows")?;
    let digests = read_table::<1>(&store, path, "digests")?;
    if digests.len() != blocks.len() {
        return Err(Error::format(
            path.join("digests"),
            format!("{} digests for {} blocks", digests.len(), blocks.len()),
        ));
    }

    let samples = open_array(&store, path, "samples")?;
    check_array(
        &samples,
        path,
        "samples",
        &sample_type.data_type(),
        &[blocks.len() as u64, max_len],
        &[1, max_len],
    )?;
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
            let bytes = verified_block(&samples, path, sample_type, &blocks, &digests, b)?;
            dst.copy_from_slice(&bytes);
            Ok(())
        })?;

    Ok(StoredField {
        attributes,
        sample_type,
        windows,
        blocks,
        samples: out,
        bytes_on_disk: dir.size(),
    })
}

/// Reads only the group attributes of a finished store (checking format and version), e.g. to
/// compare the CT hash before loading any samples.
pub fn read_attributes(path: &Path) -> Result<Value> {
    let dir = Dir::of(path)?;
    if !dir.is_store_dir()? {
        let olds = super::writer::old_stores(&dir);
        let partial = dir.with_suffix(".partial");
        return Err(Error::format(
            path,
            match olds.last() {
                Some(old) => format!(
                    "no light-field store here, but an interrupted overwrite left {}: bake \
                     again (it is put back first) or rename it to {}",
                    old.path().display(),
                    path.display()
                ),
                None if partial.exists()? => format!(
                    "no light-field store here, but an unfinished bake at {}: bake again to \
                     resume it (or, when sharded, run the missing shards and `lfdrr bake \
                     --finish`)",
                    partial.path().display()
                ),
                None if matches!(dir, Dir::Local(_)) => {
                    "no light-field store here (not a directory)".to_string()
                }
                None => "no light-field store here (no zarr.json under this prefix)".to_string(),
            },
        ));
    }
    let attributes = read_group_attributes(&dir)?;
    let meta = path.join("zarr.json");
    let map = attributes.as_object().expect("an object");
    let format = map.get("format").and_then(Value::as_str);
    match (
        format,
        RETIRED_FORMATS.iter().find(|(f, _)| Some(*f) == format),
    ) {
        (Some(FORMAT), _) => {}
        (Some(old), Some((_, why))) => {
            return Err(Error::format(
                &meta,
                format!(
                    "format `{old}` ({why}) is not read by this lfdrr (`{FORMAT}`): re-bake the \
                     field"
                ),
            ));
        }
        (Some(other), None) => {
            return Err(Error::format(
                &meta,
                format!("format `{other}` is not `{FORMAT}`: not an lfdrr light field"),
            ))
        }
        (None, _) => {
            return Err(Error::format(
                &meta,
                "no `format` attribute: not an lfdrr light field",
            ))
        }
    }
    // The crate version is a record, not a gate: the format, the layout's math version and
    // the digests decide what this code can read.
    if map.get("lfdrr_version").and_then(Value::as_str).is_none() {
        return Err(Error::format(
            &meta,
            format!("no `lfdrr_version` attribute; this is {VERSION}: re-bake"),
        ));
    }
    let computed = attributes_digest(map);
    match map.get("attributes_digest").and_then(Value::as_str) {
        Some(d) if d == computed => Ok(attributes),
        Some(d) => Err(Error::format(
            &meta,
            format!(
                "the attributes were edited after the bake (they digest to {computed}, the \
                 bake recorded {d}): the samples were baked for the recorded ones; re-bake the \
                 field (only `error_estimate` may be added by hand)"
            ),
        )),
        None => Err(Error::format(
            &meta,
            "no `attributes_digest` attribute: re-bake the field",
        )),
    }
}

// ---------------------------------------------------------------------------------------------
// Arrays, tables and chunks (also used by a resume)

pub(super) fn open_array(store: &Storage, root: &Path, name: &str) -> Result<StoredArray> {
    Array::open(store.clone(), &format!("/{name}")).map_err(|e| {
        Error::format(
            root.join(name).join("zarr.json"),
            format!("cannot open array `{name}`: {e}"),
        )
    })
}

/// Refuses an array whose type, shape or chunking is not what this code writes (which also
/// bounds the memory a chunk can take).
pub(super) fn check_array(
    array: &StoredArray,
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

/// Decodes one chunk to native-endian bytes: `None` if absent, an error naming the file if it
/// fails crc32c / zstd / size.
fn retrieve_chunk(
    array: &StoredArray,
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
pub(super) fn decode_block(
    samples: &StoredArray,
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

/// Reads an `[n, W]` int64 table written by the writer's `write_table`.
pub(super) fn read_table<const W: usize>(
    store: &Storage,
    root: &Path,
    name: &str,
) -> Result<Vec<[i64; W]>> {
    let array = open_array(store, root, name)?;
    let meta = root.join(name).join("zarr.json");
    let rows = array.shape().first().copied().unwrap_or(0);
    if rows > MAX_SAMPLES {
        return Err(Error::format(
            &meta,
            format!("{rows} rows: more than a light field can have ({MAX_SAMPLES})"),
        ));
    }
    check_array(
        &array,
        root,
        name,
        &data_type::int64(),
        &[rows, W as u64],
        &[TABLE_CHUNK_ROWS, W as u64],
    )?;
    // Room is made chunk by chunk, as decoded chunks arrive: reserving the rows the metadata
    // claims first would let an edited `shape` (millions of rows for a 225-row table) allocate
    // up to 4 GiB before the first missing chunk is noticed.
    let mut out = Vec::new();
    for c in 0..rows.div_ceil(TABLE_CHUNK_ROWS) {
        let bytes = retrieve_chunk(&array, &[c, 0], root, name)?
            .ok_or_else(|| Error::format(chunk_path(root, name, c, 0), "chunk is missing"))?;
        let keep = (rows - c * TABLE_CHUNK_ROWS).min(TABLE_CHUNK_ROWS) as usize;
        out.try_reserve(keep)
            .map_err(|_| Error::format(&meta, format!("{rows} rows do not fit")))?;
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

/// The group attributes from `root/zarr.json`, parsed here for errors that name the file.
pub(super) fn read_group_attributes(dir: &Dir) -> Result<Value> {
    let meta = dir.path().join("zarr.json");
    let text = dir.read("zarr.json")?;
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
