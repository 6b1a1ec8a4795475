//! Where a store lives: [`Dir`], a local folder or (with the `object-store` feature) a prefix
//! of an S3-compatible object store, named `s3://bucket/key`. Every path that takes a store
//! takes either; the writer and the reader use only the operations here, so that a bake, a
//! resume, a sharded bake and an open mean the same on both.
//!
//! On a local folder every write is temp + fsync + rename ([`super::atomic`]) and a folder is
//! renamed in one step. An object store writes each object whole (a PUT is atomic) but cannot
//! rename a prefix: a "rename" copies every object, the group's `zarr.json` last (a store is
//! there once its `zarr.json` is), then deletes the source, its `zarr.json` first. A rename cut
//! short leaves the source whole, so that running the step again completes it.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use zarrs::array::Array;
use zarrs::storage::ReadableWritableStorageTraits;

use super::atomic::{sweep_tmp, sync_parent, with_suffix, AtomicFsStore};
use crate::error::{Error, Result};

/// A store's storage, as zarrs reads and writes it.
pub(super) type Storage = Arc<dyn ReadableWritableStorageTraits>;
/// An array of a store.
pub(super) type StoredArray = Array<dyn ReadableWritableStorageTraits>;

/// The scheme of the object-store locations.
pub const S3_SCHEME: &str = "s3://";

/// Whether `path` names an object-store location (`s3://bucket/key`) rather than a folder.
pub fn is_object_url(path: &Path) -> bool {
    path.to_str().is_some_and(|s| s.starts_with(S3_SCHEME))
}

/// A store's folder or object-store prefix.
#[derive(Clone)]
pub(super) enum Dir {
    Local(PathBuf),
    #[cfg(feature = "object-store")]
    Object(object::ObjectDir),
}

impl Dir {
    /// The location `path` names: `s3://bucket/key` or a local folder.
    pub(super) fn of(path: &Path) -> Result<Dir> {
        if !is_object_url(path) {
            return Ok(Dir::Local(path.to_path_buf()));
        }
        #[cfg(feature = "object-store")]
        {
            object::ObjectDir::parse(path).map(Dir::Object)
        }
        #[cfg(not(feature = "object-store"))]
        {
            Err(Error::param(
                "store",
                format!(
                    "{}: this lfdrr was built without object-store support (the core crate's \
                     `object-store` feature)",
                    path.display()
                ),
            ))
        }
    }

    /// The path (or URL) that messages name.
    pub(super) fn path(&self) -> PathBuf {
        match self {
            Dir::Local(p) => p.clone(),
            #[cfg(feature = "object-store")]
            Dir::Object(o) => PathBuf::from(o.url()),
        }
    }

    /// The sibling named with `suffix` appended (`a/b` + `.partial` = `a/b.partial`).
    pub(super) fn with_suffix(&self, suffix: &str) -> Dir {
        match self {
            Dir::Local(p) => Dir::Local(with_suffix(p, suffix)),
            #[cfg(feature = "object-store")]
            Dir::Object(o) => Dir::Object(o.with_suffix(suffix)),
        }
    }

    /// zarrs' view of it.
    pub(super) fn storage(&self) -> Result<Storage> {
        match self {
            Dir::Local(p) => Ok(Arc::new(AtomicFsStore::open(p)?)),
            #[cfg(feature = "object-store")]
            Dir::Object(o) => Ok(o.storage()),
        }
    }

    /// Whether something is there: a folder, or a store's `zarr.json` under the prefix.
    pub(super) fn exists(&self) -> Result<bool> {
        match self {
            Dir::Local(p) => Ok(p.exists()),
            #[cfg(feature = "object-store")]
            Dir::Object(o) => o.has("zarr.json"),
        }
    }

    /// Whether it holds a store (a folder, or a `zarr.json` under the prefix).
    pub(super) fn is_store_dir(&self) -> Result<bool> {
        match self {
            Dir::Local(p) => Ok(p.is_dir()),
            #[cfg(feature = "object-store")]
            Dir::Object(o) => o.has("zarr.json"),
        }
    }

    /// The bytes of `key` (a `/`-separated name under it).
    pub(super) fn read(&self, key: &str) -> Result<Vec<u8>> {
        match self {
            Dir::Local(p) => {
                let file = p.join(key);
                std::fs::read(&file).map_err(|e| Error::io(&file, e))
            }
            #[cfg(feature = "object-store")]
            Dir::Object(o) => o.read(key),
        }
    }

    /// Whether `key` is there.
    pub(super) fn has(&self, key: &str) -> Result<bool> {
        match self {
            Dir::Local(p) => Ok(p.join(key).is_file()),
            #[cfg(feature = "object-store")]
            Dir::Object(o) => o.has(key),
        }
    }

    /// Removes it and everything in it.
    pub(super) fn remove_all(&self) -> Result<()> {
        match self {
            Dir::Local(p) => std::fs::remove_dir_all(p).map_err(|e| Error::io(p, e)),
            #[cfg(feature = "object-store")]
            Dir::Object(o) => o.remove_all(),
        }
    }

    /// Makes room for a new store here: the folder (and its parents) on a disk; nothing on an
    /// object store.
    pub(super) fn create(&self) -> Result<()> {
        match self {
            Dir::Local(p) => {
                if let Some(parent) = p.parent().filter(|q| !q.as_os_str().is_empty()) {
                    std::fs::create_dir_all(parent).map_err(|e| Error::io(parent, e))?;
                }
                std::fs::create_dir(p).map_err(|e| Error::io(p, e))
            }
            #[cfg(feature = "object-store")]
            Dir::Object(_) => Ok(()),
        }
    }

    /// Renames it to `to`; `Ok(false)` when a store is at `to` already (nothing moved).
    pub(super) fn rename_to(&self, to: &Dir) -> Result<bool> {
        match (self, to) {
            (Dir::Local(from), Dir::Local(dest)) => match std::fs::rename(from, dest) {
                Ok(()) => {
                    sync_parent(dest);
                    Ok(true)
                }
                Err(_) if dest.join("zarr.json").is_file() => Ok(false),
                Err(e) => Err(Error::io(dest, e)),
            },
            #[cfg(feature = "object-store")]
            (Dir::Object(from), Dir::Object(dest)) => from.rename_to(dest),
            #[cfg(feature = "object-store")]
            _ => unreachable!("a store's siblings share its backend"),
        }
    }

    /// Entries beside it named its name followed by `infix` and anything, sorted.
    pub(super) fn siblings(&self, infix: &str) -> Vec<Dir> {
        match self {
            Dir::Local(p) => local_siblings(p, infix)
                .into_iter()
                .map(Dir::Local)
                .collect(),
            #[cfg(feature = "object-store")]
            Dir::Object(o) => o.siblings(infix).into_iter().map(Dir::Object).collect(),
        }
    }

    /// When it was last written (its `zarr.json` on an object store).
    pub(super) fn modified(&self) -> Option<std::time::SystemTime> {
        match self {
            Dir::Local(p) => std::fs::metadata(p).and_then(|m| m.modified()).ok(),
            #[cfg(feature = "object-store")]
            Dir::Object(o) => o.modified(),
        }
    }

    /// Bytes of everything in it (0 for what cannot be read).
    pub(super) fn size(&self) -> u64 {
        match self {
            Dir::Local(p) => local_size(p),
            #[cfg(feature = "object-store")]
            Dir::Object(o) => o.size(),
        }
    }

    /// Removes what writes killed before their rename left (nothing on an object store,
    /// whose writes leave nothing behind).
    pub(super) fn sweep_tmp(&self) {
        match self {
            Dir::Local(p) => sweep_tmp(p),
            #[cfg(feature = "object-store")]
            Dir::Object(_) => {}
        }
    }
}

/// Entries beside `path` named `path`'s name followed by `infix` and anything, sorted.
fn local_siblings(path: &Path, infix: &str) -> Vec<PathBuf> {
    let (Some(dir), Some(name)) = (path.parent(), path.file_name()) else {
        return Vec::new();
    };
    let dir = if dir.as_os_str().is_empty() {
        Path::new(".")
    } else {
        dir
    };
    let prefix = format!("{}{infix}", name.to_string_lossy());
    let mut found: Vec<PathBuf> = std::fs::read_dir(dir)
        .map(|entries| {
            entries
                .flatten()
                .filter(|e| e.file_name().to_string_lossy().starts_with(&prefix))
                .map(|e| e.path())
                .collect()
        })
        .unwrap_or_default();
    found.sort();
    found
}

/// Size of all files under `dir` (0 for what cannot be read).
fn local_size(dir: &Path) -> u64 {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return 0;
    };
    entries
        .flatten()
        .map(|e| match e.file_type() {
            Ok(t) if t.is_dir() => local_size(&e.path()),
            Ok(_) => e.metadata().map_or(0, |m| m.len()),
            Err(_) => 0,
        })
        .sum()
}

#[cfg(feature = "object-store")]
mod object {
    //! S3-compatible object stores through `object_store` (zarrs' `zarrs_object_store`
    //! backend), configured by the standard AWS environment variables: `AWS_ACCESS_KEY_ID`,
    //! `AWS_SECRET_ACCESS_KEY`, `AWS_SESSION_TOKEN`, `AWS_REGION` / `AWS_DEFAULT_REGION`,
    //! `AWS_ENDPOINT_URL` (any S3-compatible server; plain `http://` allowed when the endpoint
    //! says so). The async client runs on one runtime of this module's own.

    use std::path::Path;
    use std::sync::{Arc, OnceLock};

    use futures::{StreamExt, TryStreamExt};
    use object_store::path::Path as Key;
    use object_store::{ObjectStore, ObjectStoreExt};
    use zarrs_object_store::AsyncObjectStore;
    use zarrs_storage::storage_adapter::async_to_sync::{
        AsyncToSyncBlockOn, AsyncToSyncStorageAdapter,
    };

    use super::Storage;
    use crate::error::{Error, Result};

    /// The runtime every object-store request runs on.
    fn runtime() -> &'static tokio::runtime::Runtime {
        static RUNTIME: OnceLock<tokio::runtime::Runtime> = OnceLock::new();
        RUNTIME.get_or_init(|| {
            tokio::runtime::Builder::new_multi_thread()
                .worker_threads(2)
                .thread_name("lfdrr-object-store")
                .enable_all()
                .build()
                .expect("a tokio runtime starts")
        })
    }

    /// Runs `future` to completion from synchronous code; from a thread of another tokio
    /// runtime (the HTTP service) too, by leaving its worker for the time of the call.
    pub(super) fn block_on<F: std::future::Future>(future: F) -> F::Output {
        match tokio::runtime::Handle::try_current() {
            Ok(h) if h.runtime_flavor() == tokio::runtime::RuntimeFlavor::MultiThread => {
                tokio::task::block_in_place(|| runtime().block_on(future))
            }
            _ => runtime().block_on(future),
        }
    }

    #[derive(Clone, Copy)]
    pub(super) struct BlockOn;

    impl AsyncToSyncBlockOn for BlockOn {
        fn block_on<F: core::future::Future>(&self, future: F) -> F::Output {
            block_on(future)
        }
    }

    /// One bucket's client, made once per bucket from the environment.
    fn bucket(name: &str) -> Result<Arc<dyn ObjectStore>> {
        use std::collections::HashMap;
        use std::sync::Mutex;
        static CLIENTS: OnceLock<Mutex<HashMap<String, Arc<dyn ObjectStore>>>> = OnceLock::new();
        let mut clients = CLIENTS
            .get_or_init(Default::default)
            .lock()
            .unwrap_or_else(|e| e.into_inner());
        if let Some(c) = clients.get(name) {
            return Ok(c.clone());
        }
        let endpoint = std::env::var("AWS_ENDPOINT_URL")
            .or_else(|_| std::env::var("AWS_ENDPOINT"))
            .ok();
        let mut builder = object_store::aws::AmazonS3Builder::from_env().with_bucket_name(name);
        if endpoint
            .as_deref()
            .is_some_and(|e| e.starts_with("http://"))
        {
            builder = builder.with_allow_http(true);
        }
        let client: Arc<dyn ObjectStore> = Arc::new(builder.build().map_err(|e| {
            Error::param(
                "store",
                format!("s3://{name}: cannot configure the object store: {e}"),
            )
        })?);
        clients.insert(name.to_string(), client.clone());
        Ok(client)
    }

    /// A prefix `key` of bucket `bucket`: `s3://bucket/key`.
    #[derive(Clone)]
    pub(crate) struct ObjectDir {
        bucket_name: String,
        key: String,
        client: Arc<dyn ObjectStore>,
    }

    impl ObjectDir {
        pub(super) fn parse(path: &Path) -> Result<Self> {
            let url = path.to_str().unwrap_or_default();
            let rest = &url[super::S3_SCHEME.len()..];
            let (bucket_name, key) = rest.split_once('/').unwrap_or((rest, ""));
            let key = key.trim_end_matches('/');
            if bucket_name.is_empty() || key.is_empty() || key.split('/').any(str::is_empty) {
                return Err(Error::param(
                    "store",
                    format!("{url}: give s3://BUCKET/KEY (a bucket and a key, no empty parts)"),
                ));
            }
            Ok(ObjectDir {
                bucket_name: bucket_name.to_string(),
                key: key.to_string(),
                client: bucket(bucket_name)?,
            })
        }

        pub(super) fn url(&self) -> String {
            format!("{}{}/{}", super::S3_SCHEME, self.bucket_name, self.key)
        }

        fn error(&self, key: &str, e: impl std::fmt::Display) -> Error {
            Error::format(
                std::path::PathBuf::from(format!("{}/{key}", self.url())),
                e.to_string(),
            )
        }

        pub(super) fn with_suffix(&self, suffix: &str) -> Self {
            ObjectDir {
                key: format!("{}{suffix}", self.key),
                ..self.clone()
            }
        }

        fn object(&self, key: &str) -> Key {
            Key::from(format!("{}/{key}", self.key))
        }

        /// Every object under the prefix (as keys of the bucket), with its size and time.
        fn list(&self) -> Result<Vec<object_store::ObjectMeta>> {
            let prefix = Key::from(self.key.as_str());
            block_on(self.client.list(Some(&prefix)).try_collect::<Vec<_>>())
                .map_err(|e| self.error("", format!("cannot list: {e}")))
        }

        pub(super) fn storage(&self) -> Storage {
            let prefixed = object_store::prefix::PrefixStore::new(
                self.client.clone(),
                Key::from(self.key.as_str()),
            );
            Arc::new(AsyncToSyncStorageAdapter::new(
                Arc::new(AsyncObjectStore::new(prefixed)),
                BlockOn,
            ))
        }

        /// Whether `key` is there; an unreachable or refusing server is an error, not "no".
        pub(super) fn has(&self, key: &str) -> Result<bool> {
            match block_on(self.client.head(&self.object(key))) {
                Ok(_) => Ok(true),
                Err(object_store::Error::NotFound { .. }) => Ok(false),
                Err(e) => Err(self.error(key, format!("cannot reach the object store: {e}"))),
            }
        }

        pub(super) fn read(&self, key: &str) -> Result<Vec<u8>> {
            let get = async {
                let got = self.client.get(&self.object(key)).await?;
                got.bytes().await
            };
            match block_on(get) {
                Ok(bytes) => Ok(bytes.to_vec()),
                Err(object_store::Error::NotFound { .. }) => {
                    Err(self.error(key, "not found (no such object)"))
                }
                Err(e) => Err(self.error(key, format!("cannot read: {e}"))),
            }
        }

        pub(super) fn remove_all(&self) -> Result<()> {
            // The group's zarr.json first: what remains is no longer a store.
            let mut objects = self.list()?;
            let root = self.object("zarr.json");
            objects.sort_by_key(|o| o.location != root);
            for o in objects {
                block_on(self.client.delete(&o.location))
                    .map_err(|e| self.error("", format!("cannot delete {}: {e}", o.location)))?;
            }
            Ok(())
        }

        pub(super) fn rename_to(&self, to: &ObjectDir) -> Result<bool> {
            if to.has("zarr.json")? {
                return Ok(false);
            }
            let from_root = self.object("zarr.json");
            let objects = self.list()?;
            let strip = format!("{}/", self.key);
            // Concurrent copies, then the root's alone.
            let (rest, root): (Vec<_>, Vec<_>) =
                objects.iter().partition(|o| o.location != from_root);
            let copy_all = |list: Vec<&object_store::ObjectMeta>| {
                block_on(
                    futures::stream::iter(list.into_iter().map(|o| {
                        let rel = o.location.as_ref().strip_prefix(&strip).unwrap_or_default();
                        let dest = to.object(rel);
                        async move { self.client.copy(&o.location, &dest).await }
                    }))
                    .buffer_unordered(16)
                    .try_collect::<Vec<()>>(),
                )
            };
            copy_all(rest).map_err(|e| self.error("", format!("cannot copy: {e}")))?;
            copy_all(root).map_err(|e| self.error("", format!("cannot copy: {e}")))?;
            self.remove_all()?;
            Ok(true)
        }

        pub(super) fn siblings(&self, infix: &str) -> Vec<ObjectDir> {
            let (parent, name) = match self.key.rsplit_once('/') {
                Some((p, n)) => (Some(p.to_string()), n.to_string()),
                None => (None, self.key.clone()),
            };
            let start = format!("{name}{infix}");
            let listing = block_on(
                self.client
                    .list_with_delimiter(parent.as_deref().map(Key::from).as_ref()),
            );
            let Ok(listing) = listing else {
                return Vec::new();
            };
            let mut found: Vec<ObjectDir> = listing
                .common_prefixes
                .iter()
                .filter_map(|p| p.filename().map(str::to_string))
                .filter(|n| n.starts_with(&start))
                .map(|n| ObjectDir {
                    key: match &parent {
                        Some(p) => format!("{p}/{n}"),
                        None => n,
                    },
                    ..self.clone()
                })
                .collect();
            found.sort_by(|a, b| a.key.cmp(&b.key));
            found
        }

        pub(super) fn modified(&self) -> Option<std::time::SystemTime> {
            block_on(self.client.head(&self.object("zarr.json")))
                .ok()
                .map(|m| m.last_modified.into())
        }

        pub(super) fn size(&self) -> u64 {
            self.list()
                .map(|l| l.iter().map(|o| o.size).sum())
                .unwrap_or(0)
        }
    }
}
