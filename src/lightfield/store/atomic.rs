//! Crash-safe files: [`AtomicFsStore`], a Zarr filesystem store whose every write goes through a
//! temp file, an fsync and a rename ([`atomic_write`]), plus the helpers that clean up after a
//! killed write ([`sweep_tmp`]), make a rename durable ([`sync_parent`]) and name the sibling
//! paths a bake goes through ([`with_suffix`]).

use std::ffi::OsString;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

use zarrs::filesystem::FilesystemStore;
use zarrs::storage::byte_range::ByteRangeIterator;
use zarrs::storage::{
    store_set_partial_many, Bytes, MaybeBytesIterator, OffsetBytesIterator, ReadableStorageTraits,
    StorageError, StoreKey, StorePrefix, WritableStorageTraits,
};

use crate::error::{Error, Result};

/// Suffix of the temp file a write goes through before its rename.
const TMP_SUFFIX: &str = ".lfdrr-tmp";

/// A filesystem store whose every write goes through a temp file and a rename: a reader, or a
/// resume after kill -9, sees the old file or the new one, never a torn one.
#[derive(Clone)]
pub(crate) struct AtomicFsStore {
    inner: Arc<FilesystemStore>,
}

impl AtomicFsStore {
    pub(crate) fn open(root: &Path) -> Result<Self> {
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
pub(super) fn sweep_tmp(dir: &Path) {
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
pub(super) fn sync_parent(path: &Path) {
    if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
        if let Ok(d) = std::fs::File::open(parent) {
            let _ = d.sync_all();
        }
    }
}

/// `path` with `suffix` appended to its last component (`a/b` + `.partial` = `a/b.partial`).
pub(super) fn with_suffix(path: &Path, suffix: &str) -> PathBuf {
    let mut s = OsString::from(path.as_os_str());
    s.push(suffix);
    PathBuf::from(s)
}
