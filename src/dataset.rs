//! A DRR dataset store (format `lfdrr-dataset-1`, docs/formats.md): DRRs of many CTs at many
//! poses in one Zarr v3 group that zarr-python, dask.array and xarray open as it is. `lfdrr
//! dataset` writes it on one machine; `lfdrr.distributed.dataset` writes the same layout from
//! a Dask cluster.
//!
//! ```text
//! PATH/zarr.json   group; attributes: format, lfdrr_version, geometry, quantity, the CTs...
//! PATH/drrs        [n_ct, n_pose, rows, cols] float32, chunks [1, chunk_poses, rows, cols], NaN
//! PATH/poses       [n_ct, n_pose, 6] float64, chunks [1, n_pose, 6]
//! PATH/done        [n_ct, n_chunks] uint8, chunks [1, 1]: 1 once that chunk of drrs is written
//! ```
//! A chunk's DRRs are written before its `done` flag, every file by temp + rename: a run killed
//! midway, run again with the same attributes, renders only the chunks not flagged.

use std::path::Path;
use std::sync::Arc;

use serde_json::{Map, Value};
use zarrs::array::codec::{BytesCodec, ZstdCodec};
use zarrs::array::{data_type, Array, ArrayBuilder, FillValue};
use zarrs::group::GroupBuilder;

use crate::error::{Error, Result};
use crate::lightfield::store::AtomicFsStore;

/// The `format` attribute of a dataset store.
pub const FORMAT: &str = "lfdrr-dataset-1";

/// An open dataset store: where each chunk goes, and which are written.
pub struct DatasetStore {
    drrs: Array<AtomicFsStore>,
    done: Array<AtomicFsStore>,
    path: std::path::PathBuf,
    n_pose: u64,
    rows: u64,
    cols: u64,
    chunk_poses: u64,
}

/// The shape of a dataset: `n_ct` CTs, `poses[c]` the poses of CT `c` (every CT the same
/// number), `rows` x `cols` pixels, `chunk_poses` poses per chunk.
pub struct DatasetShape<'a> {
    pub poses: &'a [Vec<[f64; 6]>],
    pub rows: u64,
    pub cols: u64,
    pub chunk_poses: u64,
}

impl DatasetStore {
    /// Creates the store at `path` with `attributes` (a JSON object; `format` and
    /// `lfdrr_version` are added), or opens the one a killed run left, which must have the same
    /// attributes and poses (refused otherwise, naming what differs). Returns it and, per CT,
    /// which chunks are already written.
    pub fn create_or_open(
        path: &Path,
        attributes: &Value,
        shape: &DatasetShape,
    ) -> Result<(DatasetStore, Vec<Vec<bool>>)> {
        let attributes = with_format(attributes)?;
        let n_ct = shape.poses.len() as u64;
        let n_pose = shape.poses.first().map_or(0, Vec::len) as u64;
        if n_ct == 0 || n_pose == 0 || shape.poses.iter().any(|p| p.len() as u64 != n_pose) {
            return Err(Error::param(
                "poses",
                "give every CT the same number of poses, at least one",
            ));
        }
        if shape.chunk_poses == 0 {
            return Err(Error::param("chunk_poses", "must be at least 1"));
        }
        let existed = path.join("zarr.json").is_file();
        if !existed {
            create(path, &attributes, shape, n_pose)?;
        }
        let store = Arc::new(AtomicFsStore::open(path)?);
        if existed {
            check_same(path, &store, &attributes, shape)?;
        }
        let open = |name: &str| {
            Array::open(store.clone(), &format!("/{name}"))
                .map_err(|e| Error::format(path.join(name), e.to_string()))
        };
        let ds = DatasetStore {
            drrs: open("drrs")?,
            done: open("done")?,
            path: path.to_path_buf(),
            n_pose,
            rows: shape.rows,
            cols: shape.cols,
            chunk_poses: shape.chunk_poses,
        };
        let done = (0..n_ct)
            .map(|c| (0..ds.n_chunks()).map(|k| ds.is_done(c, k)).collect())
            .collect::<Result<_>>()?;
        Ok((ds, done))
    }

    /// Chunks per CT.
    pub fn n_chunks(&self) -> u64 {
        self.n_pose.div_ceil(self.chunk_poses)
    }

    /// The pose range `[start, end)` of chunk `k`.
    pub fn chunk_poses(&self, k: u64) -> std::ops::Range<usize> {
        let start = k * self.chunk_poses;
        start as usize..(start + self.chunk_poses).min(self.n_pose) as usize
    }

    fn is_done(&self, c: u64, k: u64) -> Result<bool> {
        let flag = self
            .done
            .retrieve_chunk_if_exists::<Vec<u8>>(&[c, k])
            .map_err(|e| Error::format(self.path.join("done"), e.to_string()))?;
        Ok(flag.is_some_and(|f| f.first() == Some(&1)))
    }

    /// Writes chunk `k` of CT `c` (its DRRs one after the other, `rows * cols` each), then its
    /// `done` flag.
    pub fn write_chunk(&self, c: u64, k: u64, images: &[f32]) -> Result<()> {
        let per = (self.rows * self.cols) as usize;
        let n = self.chunk_poses(k).len();
        if images.len() != n * per {
            return Err(Error::param(
                "images",
                format!("chunk {k} needs {n} images of {per} pixels"),
            ));
        }
        let mut chunk = vec![f32::NAN; self.chunk_poses as usize * per];
        chunk[..images.len()].copy_from_slice(images);
        self.drrs
            .store_chunk(&[c, k, 0, 0], chunk.as_slice())
            .map_err(|e| Error::format(self.path.join("drrs"), e.to_string()))?;
        self.done
            .store_chunk(&[c, k], &[1u8][..])
            .map_err(|e| Error::format(self.path.join("done"), e.to_string()))
    }
}

/// A dataset store read whole (for checks and small datasets; dask.array or zarr-python read
/// large ones lazily).
#[derive(Clone, Debug)]
pub struct DatasetContents {
    pub attributes: Value,
    /// `[n_ct, n_pose, rows, cols]`.
    pub shape: [u64; 4],
    /// Every DRR, row-major in `shape` (NaN where not written).
    pub drrs: Vec<f32>,
    /// `[n_ct, n_chunks]`: 1 where written.
    pub done: Vec<u8>,
}

/// Reads the dataset store at `path` whole.
pub fn read(path: &Path) -> Result<DatasetContents> {
    let meta = path.join("zarr.json");
    let text = std::fs::read(&meta).map_err(|e| Error::io(&meta, e))?;
    let json: Value = serde_json::from_slice(&text)
        .map_err(|e| Error::format(&meta, format!("malformed zarr.json: {e}")))?;
    let attributes = json.get("attributes").cloned().unwrap_or(Value::Null);
    if attributes.get("format").and_then(Value::as_str) != Some(FORMAT) {
        return Err(Error::format(&meta, format!("not an {FORMAT} store")));
    }
    let store = Arc::new(AtomicFsStore::open(path)?);
    let read_all = |name: &str| -> Result<(Vec<u64>, Array<AtomicFsStore>)> {
        let a: Array<AtomicFsStore> = Array::open(store.clone(), &format!("/{name}"))
            .map_err(|e| Error::format(path.join(name), e.to_string()))?;
        Ok((a.shape().to_vec(), a))
    };
    let (shape, drrs) = read_all("drrs")?;
    let (_, done) = read_all("done")?;
    let subset = |s: &[u64]| zarrs::array::ArraySubset::new_with_shape(s.to_vec());
    let err =
        |name: &str, e: zarrs::array::ArrayError| Error::format(path.join(name), e.to_string());
    let values = drrs
        .retrieve_array_subset::<Vec<f32>>(&subset(&shape))
        .map_err(|e| err("drrs", e))?;
    let flags = done
        .retrieve_array_subset::<Vec<u8>>(&subset(done.shape()))
        .map_err(|e| err("done", e))?;
    let shape: [u64; 4] = shape
        .try_into()
        .map_err(|_| Error::format(path.join("drrs"), "not 4-D"))?;
    Ok(DatasetContents {
        attributes,
        shape,
        drrs: values,
        done: flags,
    })
}

fn with_format(attributes: &Value) -> Result<Map<String, Value>> {
    let mut map = match attributes {
        Value::Object(m) => m.clone(),
        _ => return Err(Error::param("attributes", "must be a JSON object")),
    };
    map.insert("format".into(), FORMAT.into());
    map.insert("lfdrr_version".into(), env!("CARGO_PKG_VERSION").into());
    Ok(map)
}

/// Writes the group and its three arrays (the poses whole), the group's zarr.json last.
fn create(
    path: &Path,
    attributes: &Map<String, Value>,
    shape: &DatasetShape,
    n_pose: u64,
) -> Result<()> {
    std::fs::create_dir_all(path).map_err(|e| Error::io(path, e))?;
    let store = Arc::new(AtomicFsStore::open(path)?);
    let n_ct = shape.poses.len() as u64;
    let build = |name: &str, dims: Vec<u64>, chunk: Vec<u64>, dtype, fill, names: Vec<&str>| {
        let array = ArrayBuilder::new(dims, chunk, dtype, fill)
            .array_to_bytes_codec(Arc::new(BytesCodec::little()))
            .bytes_to_bytes_codecs(vec![Arc::new(ZstdCodec::new(3, false))])
            .dimension_names(Some(names))
            .build(store.clone(), &format!("/{name}"))
            .map_err(|e| Error::format(path.join(name), e.to_string()))?;
        array
            .store_metadata()
            .map_err(|e| Error::format(path.join(name), e.to_string()))?;
        Ok::<_, Error>(array)
    };
    build(
        "drrs",
        vec![n_ct, n_pose, shape.rows, shape.cols],
        vec![1, shape.chunk_poses, shape.rows, shape.cols],
        data_type::float32(),
        FillValue::from(f32::NAN),
        vec!["ct", "pose", "row", "col"],
    )?;
    let poses = build(
        "poses",
        vec![n_ct, n_pose, 6],
        vec![1, n_pose, 6],
        data_type::float64(),
        FillValue::from(0.0f64),
        vec!["ct", "pose", "dof"],
    )?;
    for (c, table) in shape.poses.iter().enumerate() {
        let flat: Vec<f64> = table.iter().flatten().copied().collect();
        poses
            .store_chunk(&[c as u64, 0, 0], flat.as_slice())
            .map_err(|e| Error::format(path.join("poses"), e.to_string()))?;
    }
    build(
        "done",
        vec![n_ct, n_pose.div_ceil(shape.chunk_poses)],
        vec![1, 1],
        data_type::uint8(),
        FillValue::from(0u8),
        vec!["ct", "chunk"],
    )?;
    GroupBuilder::new()
        .attributes(attributes.clone())
        .build(store, "/")
        .map_err(|e| Error::format(path.join("zarr.json"), e.to_string()))?
        .store_metadata()
        .map_err(|e| Error::format(path.join("zarr.json"), e.to_string()))
}

/// A store a killed run left must be of the same attributes, shape and poses.
fn check_same(
    path: &Path,
    store: &Arc<AtomicFsStore>,
    attributes: &Map<String, Value>,
    shape: &DatasetShape,
) -> Result<()> {
    let meta = path.join("zarr.json");
    let text = std::fs::read(&meta).map_err(|e| Error::io(&meta, e))?;
    let json: Value = serde_json::from_slice(&text)
        .map_err(|e| Error::format(&meta, format!("malformed zarr.json: {e}")))?;
    let found = json
        .get("attributes")
        .and_then(Value::as_object)
        .cloned()
        .unwrap_or_default();
    let differ = crate::lightfield::store::differing_keys(attributes, &found);
    let refuse = |what: String| {
        Error::format(
            path,
            format!("a dataset of other {what} is here: give another store, or remove it"),
        )
    };
    if !differ.is_empty() {
        return Err(refuse(format!("settings (attributes {differ:?} differ)")));
    }
    let poses: Array<AtomicFsStore> = Array::open(store.clone(), "/poses")
        .map_err(|e| Error::format(path.join("poses"), e.to_string()))?;
    let n_pose = shape.poses[0].len() as u64;
    let want_shape = [shape.poses.len() as u64, n_pose, 6];
    if poses.shape() != want_shape {
        return Err(refuse(format!("poses (shape {:?})", poses.shape())));
    }
    for (c, table) in shape.poses.iter().enumerate() {
        let found = poses
            .retrieve_chunk::<Vec<f64>>(&[c as u64, 0, 0])
            .map_err(|e| Error::format(path.join("poses"), e.to_string()))?;
        let want: Vec<f64> = table.iter().flatten().copied().collect();
        if found != want {
            return Err(refuse(format!("poses (those of CT {c})")));
        }
    }
    Ok(())
}
