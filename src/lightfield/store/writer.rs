//! Writing a store: [`StoreWriter`] creates `PATH.partial/` (fully initialized or not at all),
//! resumes an interrupted bake of the identical layout (re-verifying every chunk already there),
//! writes blocks from any thread and [`finish`](StoreWriter::finish)es by renaming to `PATH`; plus
//! the array and table writers it uses (codecs, chunking, metadata).

use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use rayon::prelude::*;
use serde_json::{Map, Value};
use zarrs::array::codec::{BytesCodec, Crc32cCodec, ZstdCodec};
use zarrs::array::{data_type, ArrayBuilder, ArrayBytes, CodecOptions, DataType, FillValue};
use zarrs::group::GroupBuilder;

use super::atomic::with_suffix;
use super::dir::{Dir, Storage, StoredArray};
use super::reader::{check_array, decode_block, open_array, read_group_attributes, read_table};
use super::{
    attributes_digest, block_digest, chunk_key, chunk_path, swap_le_ne, validate_blocks,
    SampleType, Shard, StoreLayout, StoreMode, FORMAT, MAX_SAMPLES, TABLE_CHUNK_ROWS, VERSION,
    ZSTD_LEVEL,
};
use crate::error::{Error, Result};

/// Writes a store block by block into `PATH.partial/`; see [`StoreWriter::create_or_resume`].
/// `Send + Sync`: blocks may be written from any thread, concurrently.
pub struct StoreWriter {
    path: PathBuf,
    partial: PathBuf,
    dir: Dir,
    partial_dir: Dir,
    overwrite: bool,
    sample_type: SampleType,
    blocks: Vec<(u64, u64)>,
    max_len: u64,
    samples: StoredArray,
    /// Per block: its digest once written (or verified on resume).
    digests: Mutex<Vec<Option<u64>>>,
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
    /// attributes (one of other settings is refused, or with [`StoreMode::Overwrite`] removed
    /// and started over). Returns the writer and the blocks still to write: all for a new store;
    /// for a resume, those whose chunk is absent or does not decode and verify (a corrupt chunk
    /// is rewritten). A finished store at `PATH` is refused unless `mode` is
    /// [`StoreMode::Overwrite`] (then [`finish`](Self::finish) replaces it); a caller that
    /// keeps a matching one ([`StoreMode::Resume`]) checks it with [`Self::check_finished`]
    /// first.
    pub fn create_or_resume(
        path: &Path,
        layout: &StoreLayout,
        mode: StoreMode,
    ) -> Result<(StoreWriter, Vec<usize>)> {
        Self::create_or_resume_shard(path, layout, mode, None)
    }

    /// As [`create_or_resume`](Self::create_or_resume), for one [`Shard`] of a bake that several
    /// processes run at once into the same store: `PATH.partial/` is created by whichever shard
    /// comes first (the others find it and resume it: the same settings, or refused naming what
    /// differs), only this shard's blocks are verified, and only those it owns are returned to
    /// write. A shard never overwrites (the others are writing into the store).
    pub fn create_or_resume_shard(
        path: &Path,
        layout: &StoreLayout,
        mode: StoreMode,
        shard: Option<Shard>,
    ) -> Result<(StoreWriter, Vec<usize>)> {
        let overwrite = mode == StoreMode::Overwrite;
        let dir = Self::check_mode(path, overwrite, shard)?;
        let attributes = full_attributes(layout)?;
        let max_len = validate_blocks(&layout.blocks).map_err(|r| Error::param("blocks", r))?;
        let total = layout.blocks.last().map_or(0, |b| b.1);
        if total > MAX_SAMPLES {
            return Err(Error::param(
                "blocks",
                format!("{total} samples: a light field holds at most {MAX_SAMPLES}"),
            ));
        }
        let partial = with_suffix(path, ".partial");
        let partial_dir = dir.with_suffix(".partial");

        let mut resumed = partial_dir.exists()?;
        if resumed && overwrite {
            let store = partial_dir.storage()?;
            if let Err(e) = check_resume(&partial_dir, &store, layout, &attributes, shard) {
                tracing::info!("{e}: removed (overwrite)");
                partial_dir.remove_all()?;
                resumed = false;
            }
        }
        if !resumed {
            // Another process (a shard of the same bake) may have created it meanwhile.
            resumed = !create_partial(&partial_dir, layout, &attributes, max_len)?;
        }
        let store = partial_dir.storage()?;
        if resumed {
            check_resume(&partial_dir, &store, layout, &attributes, shard)?;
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
        let mine = |b: usize| shard.is_none_or(|s| s.owns(b));
        let digests: Vec<Option<u64>> = if resumed {
            written_digests(&samples, &partial, layout, &mine)
        } else {
            vec![None; n]
        };
        let todo: Vec<usize> = (0..n)
            .filter(|&b| mine(b) && digests[b].is_none())
            .collect();
        if resumed {
            let owned = (0..n).filter(|&b| mine(b)).count();
            tracing::info!(
                "{}: resuming{}, {} of {owned} blocks already written",
                partial.display(),
                shard.map_or(String::new(), |s| format!(" shard {s}")),
                owned - todo.len()
            );
        }
        let writer = StoreWriter {
            path: path.to_path_buf(),
            partial,
            dir,
            partial_dir,
            overwrite,
            sample_type: layout.sample_type,
            blocks: layout.blocks.clone(),
            max_len,
            samples,
            digests: Mutex::new(digests),
        };
        Ok((writer, todo))
    }

    /// The store's folder, once `mode` is allowed there: a shard never overwrites, and an
    /// existing store is replaced only with overwrite (an overwrite interrupted before is
    /// recovered first).
    fn check_mode(path: &Path, overwrite: bool, shard: Option<Shard>) -> Result<Dir> {
        if let (Some(shard), true) = (shard, overwrite) {
            return Err(Error::param(
                "mode",
                format!(
                    "shard {shard}: a shard cannot bake with mode {} (the other shards write \
                     into the same store): remove the store first, then bake with mode {}",
                    StoreMode::Overwrite,
                    StoreMode::Create
                ),
            ));
        }
        let dir = Dir::of(path)?;
        recover_interrupted_overwrite(&dir)?;
        if dir.exists()? && !overwrite {
            return Err(Error::format(
                path,
                format!(
                    "already exists; bake with mode {} to keep it if its settings are these, or \
                     {} to replace it",
                    StoreMode::Resume,
                    StoreMode::Overwrite
                ),
            ));
        }
        Ok(dir)
    }

    /// Checks that the finished store at `path` holds the identical layout and attributes: a
    /// bake of these settings that [`StoreMode::Resume`] keeps as it is. Its blocks are
    /// verified when it is opened.
    pub fn check_finished(path: &Path, layout: &StoreLayout) -> Result<()> {
        let attributes = full_attributes(layout)?;
        let dir = Dir::of(path)?;
        let store = dir.storage()?;
        check_same(&dir, &store, layout, &attributes).map_err(|what| {
            Error::format(
                path,
                format!(
                    "a finished light field of different {what} is here; bake with mode {} to \
                     replace it",
                    StoreMode::Overwrite
                ),
            )
        })
    }

    /// Finishes the unfinished bake at `PATH.partial` from what it holds (its own attributes,
    /// windows and blocks; `lfdrr bake --finish`): every block is decoded and verified, the
    /// digests written and the store renamed to `PATH`, byte-identical to a bake in one
    /// process. Refused, naming the blocks, while any is missing or damaged (the shards that
    /// own them, run again, write only those). A store already finished at `PATH` is opened
    /// and verified instead.
    pub fn finish_partial(path: &Path) -> Result<FinishReport> {
        let partial = with_suffix(path, ".partial");
        let dir = Dir::of(path)?;
        let partial_dir = dir.with_suffix(".partial");
        if !partial_dir.exists()? {
            if dir.exists()? {
                let field = super::open(path)?;
                return Ok(FinishReport {
                    blocks: field.blocks.len(),
                    samples: field.blocks.last().map_or(0, |b| b.1),
                    already_finished: true,
                });
            }
            return Err(Error::format(
                &partial,
                "no unfinished bake to finish here (nor a finished one)",
            ));
        }
        let layout = partial_layout(&partial_dir)?;
        let (writer, todo) = Self::create_or_resume(path, &layout, StoreMode::Create)?;
        if !todo.is_empty() {
            return Err(Error::format(
                &partial,
                format!(
                    "cannot finish: {} of {} blocks missing or damaged (first: {:?}); run the \
                     shards again (each bakes only its blocks still missing), then finish",
                    todo.len(),
                    layout.blocks.len(),
                    &todo[..todo.len().min(8)]
                ),
            ));
        }
        writer.finish()?;
        Ok(FinishReport {
            blocks: layout.blocks.len(),
            samples: layout.blocks.last().map_or(0, |b| b.1),
            already_finished: false,
        })
    }

    /// Blocks of the store that no process has written yet (their chunk files absent; not
    /// decoded): what other shards still have to bake.
    pub fn blocks_missing(&self) -> usize {
        (0..self.blocks.len())
            .filter(|&b| {
                !self
                    .partial_dir
                    .has(&chunk_key("samples", b as u64, 0))
                    .unwrap_or(false)
            })
            .count()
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
        let digest = block_digest(block, bytes);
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
        self.digests.lock().unwrap_or_else(|e| e.into_inner())[block] = Some(digest);
        Ok(())
    }

    /// Checks every block is present, writes the per-block digests, then renames
    /// `PATH.partial` to `PATH` (replacing an old `PATH` only if `overwrite` was set).
    pub fn finish(self) -> Result<()> {
        let digests = self.digests.into_inner().unwrap_or_else(|e| e.into_inner());
        let done = digests.len();
        // An unreachable object store is its own error, not "blocks not written".
        let mut missing: Vec<usize> = Vec::new();
        for (b, digest) in digests.iter().enumerate() {
            if digest.is_none() || !self.partial_dir.has(&chunk_key("samples", b as u64, 0))? {
                missing.push(b);
            }
        }
        if !missing.is_empty() {
            return Err(Error::format(
                &self.partial,
                format!(
                    "cannot finish: {} of {} blocks not written (first: {:?})",
                    missing.len(),
                    done,
                    &missing[..missing.len().min(8)]
                ),
            ));
        }
        let table: Vec<i64> = digests
            .iter()
            .map(|d| i64::from_ne_bytes(d.expect("checked above").to_ne_bytes()))
            .collect();
        let store = self.partial_dir.storage()?;
        write_table::<1>(
            &store,
            &self.partial,
            "digests",
            &table,
            ["block", "digest"],
        )?;
        self.partial_dir.sweep_tmp();
        remove_stale_init_dirs(&self.partial_dir);
        let appeared = || {
            Error::format(
                &self.path,
                "appeared during the bake; not replaced (remove it or bake with mode overwrite)",
            )
        };
        if self.dir.exists()? {
            if !self.overwrite {
                return Err(appeared());
            }
            // Move the old store aside first, so that a failure never loses both.
            let old = self
                .dir
                .with_suffix(&format!(".old-{}", std::process::id()));
            if !self.dir.rename_to(&old)? {
                return Err(Error::format(old.path(), "is in the way of the old store"));
            }
            if !self.partial_dir.rename_to(&self.dir)? {
                return Err(appeared());
            }
            old.remove_all()?;
        } else if !self.partial_dir.rename_to(&self.dir)? {
            return Err(appeared());
        }
        Ok(())
    }
}

/// What [`StoreWriter::finish_partial`] finished.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FinishReport {
    pub blocks: usize,
    pub samples: u64,
    /// The store was already finished (opened and verified; nothing written).
    pub already_finished: bool,
}

// ---------------------------------------------------------------------------------------------
// Creation and resume

/// The layout an unfinished store at `partial` was created with, read back from it.
fn partial_layout(partial_dir: &Dir) -> Result<StoreLayout> {
    let partial = &partial_dir.path();
    let attributes = read_group_attributes(partial_dir)?;
    let zarr_json = partial.join("zarr.json");
    let sample_type: SampleType = attributes
        .get("sample_type")
        .and_then(Value::as_str)
        .ok_or_else(|| Error::format(&zarr_json, "attribute `sample_type` missing"))?
        .parse()
        .map_err(|e: Error| Error::format(&zarr_json, e.to_string()))?;
    let store = partial_dir.storage()?;
    let windows = read_table::<5>(&store, partial, "windows")?;
    let blocks = read_table::<2>(&store, partial, "blocks")?;
    if blocks.iter().any(|r| r[0] < 0 || r[1] < r[0]) {
        return Err(Error::format(
            partial.join("blocks"),
            "negative block bound",
        ));
    }
    Ok(StoreLayout {
        sample_type,
        windows,
        blocks: blocks.iter().map(|&[s, e]| (s as u64, e as u64)).collect(),
        attributes,
    })
}

/// The caller's attributes plus the store's own keys.
fn full_attributes(layout: &StoreLayout) -> Result<Map<String, Value>> {
    let mut map = match &layout.attributes {
        Value::Object(m) => m.clone(),
        Value::Null => Map::new(),
        _ => return Err(Error::param("attributes", "must be a JSON object")),
    };
    let name = layout.sample_type.name();
    if let Some(st) = map
        .get("sample_type")
        .filter(|st| st.as_str() != Some(name))
    {
        return Err(Error::param(
            "attributes",
            format!("sample_type {st} contradicts the layout's {name}"),
        ));
    }
    map.insert("format".into(), FORMAT.into());
    map.insert("lfdrr_version".into(), VERSION.into());
    map.insert("sample_type".into(), name.into());
    let digest = attributes_digest(&map);
    map.insert("attributes_digest".into(), digest.into());
    Ok(map)
}

/// Writes a complete, empty store into a scratch folder and renames it to `partial`, so that
/// `partial` only ever exists fully initialized. False when another process created `partial`
/// first (the scratch folder is removed; the caller resumes theirs).
fn create_partial(
    partial_dir: &Dir,
    layout: &StoreLayout,
    attributes: &Map<String, Value>,
    max_len: u64,
) -> Result<bool> {
    // A name no other process uses (shards on other machines may share a pid). Other
    // processes' scratch folders are left alone: they may be initializing right now (the
    // finish removes what killed ones left).
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos());
    let init_dir = partial_dir.with_suffix(&format!(".init-{}-{nanos}", std::process::id()));
    let init = &init_dir.path();
    if init_dir.exists()? {
        init_dir.remove_all()?;
    }
    init_dir.create()?;
    let store = init_dir.storage()?;
    let n_blocks = layout.blocks.len() as u64;

    let samples = build_array(
        &store,
        init,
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
    write_table::<5>(&store, init, "windows", &windows, ["window", "field"])?;
    let blocks: Vec<i64> = layout
        .blocks
        .iter()
        .flat_map(|&(s, e)| [s as i64, e as i64])
        .collect();
    write_table::<2>(&store, init, "blocks", &blocks, ["block", "range"])?;

    // The group's zarr.json last: the mark of a complete initialization.
    GroupBuilder::new()
        .attributes(attributes.clone())
        .build(store, "/")
        .map_err(|e| Error::format(init.join("zarr.json"), e.to_string()))?
        .store_metadata()
        .map_err(|e| Error::format(init.join("zarr.json"), e.to_string()))?;
    if !init_dir.rename_to(partial_dir)? {
        let _ = init_dir.remove_all();
        tracing::info!(
            "{}: created by another process first",
            partial_dir.path().display()
        );
        return Ok(false);
    }
    Ok(true)
}

/// A resume (or a shard joining the bake) must find the identical attributes, windows and
/// blocks.
fn check_resume(
    partial_dir: &Dir,
    store: &Storage,
    layout: &StoreLayout,
    attributes: &Map<String, Value>,
    shard: Option<Shard>,
) -> Result<()> {
    let partial = &partial_dir.path();
    check_same(partial_dir, store, layout, attributes).map_err(|what| match shard {
        Some(shard) => Error::format(
            partial,
            format!(
                "shard {shard}: this store is another bake's (different {what}): every shard of \
                 one store must be given the same settings"
            ),
        ),
        None => Error::format(
            partial,
            format!(
                "an interrupted bake with different {what} is here; delete it to start over \
                 (rm -r '{}'), or bake with mode {}",
                partial.display(),
                StoreMode::Overwrite
            ),
        ),
    })
}

/// Whether the store at `root` holds `attributes`, `layout.windows` and `layout.blocks`; else
/// what differs.
fn check_same(
    dir: &Dir,
    store: &Storage,
    layout: &StoreLayout,
    attributes: &Map<String, Value>,
) -> std::result::Result<(), String> {
    let root = &dir.path();
    let found = read_group_attributes(dir).map_err(|e| format!("or unreadable metadata ({e})"))?;
    let found = found
        .as_object()
        .ok_or("or unreadable metadata (not an object)")?;
    if found != attributes {
        let keys = super::differing_keys(attributes, found);
        return Err(format!("settings (attributes {keys:?})"));
    }
    let windows = read_table::<5>(store, root, "windows")
        .map_err(|e| format!("or unreadable windows ({e})"))?;
    if windows != layout.windows {
        return Err("windows".into());
    }
    let blocks = read_table::<2>(store, root, "blocks")
        .map_err(|e| format!("or unreadable blocks ({e})"))?;
    let same_blocks = blocks.len() == layout.blocks.len()
        && blocks
            .iter()
            .zip(&layout.blocks)
            .all(|(a, b)| a[0] == b.0 as i64 && a[1] == b.1 as i64);
    if !same_blocks {
        return Err("blocks".into());
    }
    Ok(())
}

/// The `PATH.old-*` that an overwrite interrupted between its steps left beside `path`
/// ([`StoreWriter::finish`] moves the old store aside, renames the new one in, then removes the
/// old one).
pub(super) fn old_stores(dir: &Dir) -> Vec<Dir> {
    dir.siblings(".old-")
}

/// Finishes what an interrupted overwrite left: with the new store in place, the old one it
/// was removing is removed; with none in place (killed between the renames), the old store is
/// put back, so that nothing is lost and nothing is orphaned.
fn recover_interrupted_overwrite(dir: &Dir) -> Result<()> {
    let mut olds = old_stores(dir);
    if olds.is_empty() {
        return Ok(());
    }
    let path = dir.path();
    if !dir.exists()? {
        // The newest by modification time is the one moved aside last.
        olds.sort_by_key(Dir::modified);
        let newest = olds.pop().expect("not empty");
        tracing::warn!(
            "{}: an interrupted overwrite left the previous store at {}: putting it back",
            path.display(),
            newest.path().display()
        );
        newest.rename_to(dir)?;
    }
    for old in olds {
        tracing::warn!(
            "{}: removing {}, left by an interrupted overwrite",
            path.display(),
            old.path().display()
        );
        old.remove_all()?;
    }
    Ok(())
}

/// Removes the leftovers of initializations killed midway (`PATH.partial.init-<pid>-<time>`):
/// never a real store. Run by the finish, when no process initializes the store any more.
fn remove_stale_init_dirs(partial_dir: &Dir) {
    for init in partial_dir.siblings(".init-") {
        let _ = init.remove_all();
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
    store: &Storage,
    root: &Path,
    name: &str,
    shape: Vec<u64>,
    chunk: Vec<u64>,
    dtype: DataType,
    elem: usize,
    dims: [&str; 2],
) -> Result<StoredArray> {
    ArrayBuilder::new(shape, chunk, dtype, FillValue::new(vec![0u8; elem]))
        .array_to_bytes_codec(Arc::new(BytesCodec::little()))
        .bytes_to_bytes_codecs(vec![
            Arc::new(ZstdCodec::new(ZSTD_LEVEL, false)),
            Arc::new(Crc32cCodec::new()),
        ])
        .dimension_names(Some(dims))
        .build(store.clone(), &format!("/{name}"))
        .map_err(|e| Error::format(root.join(name), e.to_string()))
}

fn store_chunk(
    array: &StoredArray,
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

/// Writes an `[n, W]` int64 table in chunks of [`TABLE_CHUNK_ROWS`] rows.
fn write_table<const W: usize>(
    store: &Storage,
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

/// The digest of each block of `mine` already written to `samples` (decoded and checked),
/// `None` for the others and for a block that does not decode (it will be rewritten).
fn written_digests(
    samples: &zarrs::array::Array<dyn zarrs::storage::ReadableWritableStorageTraits>,
    partial: &Path,
    layout: &StoreLayout,
    mine: &(dyn Fn(usize) -> bool + Sync),
) -> Vec<Option<u64>> {
    (0..layout.blocks.len())
        .into_par_iter()
        .map(|b| {
            if !mine(b) {
                return None;
            }
            match decode_block(samples, partial, layout.sample_type, &layout.blocks, b) {
                Ok(found) => found.map(|bytes| block_digest(b, &bytes)),
                Err(e) => {
                    tracing::warn!("{e}; block {b} will be rewritten");
                    None
                }
            }
        })
        .collect()
}
