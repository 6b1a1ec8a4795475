"""lfdrr on a Dask cluster: sharded bakes and DRR datasets (``pip install lfdrr[distributed]``).

The same code runs on a ``dask.distributed.LocalCluster`` of worker processes on one machine
and on a Slurm or Kubernetes cluster (dask-jobqueue, dask-kubernetes); lfdrr has no scheduler
of its own. Each worker process opens one GPU device (``lfdrr.adapter()``) on first use and
shares it between its threads: give workers one thread each (``threads_per_worker=1``) unless
they have a GPU each to share. Stores and CTs are paths every worker can read (a shared
filesystem).

* ``bake(ct, store, client=..., shards=N, **options)``: ``lfdrr.bake`` split into ``N`` shards
  (``lfdrr bake --shard I/N``) mapped onto the workers, then finished (``lfdrr.finish_bake``):
  the store is byte-identical to a bake in one process. A killed worker's shard is rerun by
  Dask and resumes; a rerun of the whole call bakes only what is missing.
* ``dataset(cts, poses, store, client=..., ...)``: DRRs of many CTs at many poses, written
  straight into one Zarr v3 store (``drrs [n_ct, n_pose, rows, cols]`` float32, ``poses
  [n_ct, n_pose, 6]``, the geometry and each CT's identity as attributes) that zarr-python,
  dask.array and xarray open as it is. Per CT a light field (baked, or reused when one of that
  CT and space exists) or the ray-march, the poses rendered in chunks; a rerun after a killed
  worker or client renders only the chunks not yet written.
"""

from __future__ import annotations

import json
import os
import pathlib
from typing import Any, Callable, Dict, List, Mapping, Optional, Sequence, Union

import numpy as np

import lfdrr

__all__ = ["bake", "dataset", "DatasetReport"]

PathLike = Union[str, "os.PathLike[str]"]

# The format a dataset store's attributes name (bumped if its layout changes).
DATASET_FORMAT = "lfdrr-dataset-1"


def _client(client: Any) -> Any:
    if client is not None:
        return client
    from distributed import get_client

    try:
        return get_client()
    except ValueError as e:
        raise ValueError(
            "no Dask client: pass client=distributed.Client(...) (or create one first)"
        ) from e


def _path(value: Any, name: str) -> str:
    if isinstance(value, lfdrr.Volume):
        if value.source is None:
            raise TypeError(
                f"{name}: a Volume made in memory cannot reach the workers: give the path of "
                "a CT file every worker can read"
            )
        return os.fspath(value.source)
    return os.fspath(value)


def _n_workers(client: Any) -> int:
    return max(1, len(client.scheduler_info().get("workers", {})))


# ---------------------------------------------------------------------------------------------
# Sharded bakes


def _bake_shard(ct: str, store: str, shard: tuple, options: Dict[str, Any]) -> str:
    lfdrr.bake(ct, store, shard=shard, progress=False, **options)
    return f"{shard[0]}/{shard[1]}"


def _finish(store: str) -> int:
    return lfdrr.finish_bake(store).info["total_samples"]


def bake(
    ct: Union[PathLike, "lfdrr.Volume"],
    store: PathLike,
    *,
    client: Any = None,
    shards: Optional[int] = None,
    progress: bool = True,
    retries: int = 2,
    open: bool = True,
    **options: Any,
) -> Optional["lfdrr.LightField"]:
    """Bakes ``ct`` into ``store`` as ``lfdrr.bake(ct, store, **options)`` does, in ``shards``
    shards (default: one per worker of ``client``) run on the cluster, then finishes the store
    on a worker. ``ct``: a CT path the workers can read (or a Volume read from one).
    ``options``: ``lfdrr.bake``'s (``space``, ``budget``, ``param``, ``sample``, ``mode``,
    ``step_vox``, ``materials``, ``block_samples``...); ``mode="resume"`` keeps a finished
    store of these settings. A shard whose worker dies is rerun (up to ``retries`` times) and
    resumes its blocks. ``progress``: a progress bar of the shards on the client. Returns the
    field opened on the client (``open=False``: ``None``)."""
    if "shard" in options:
        raise TypeError("bake: shards are chosen here (give shards=N, not shard=)")
    client = _client(client)
    ct_path, store_path = _path(ct, "ct"), os.fspath(store)
    n = shards if shards is not None else _n_workers(client)
    if not isinstance(n, int) or n < 1:
        raise ValueError(f"shards: {n!r}: give a number >= 1")
    from dask.base import tokenize

    token = tokenize(ct_path, store_path, n, sorted(options.items()))
    futures = [
        client.submit(
            _bake_shard,
            ct_path,
            store_path,
            (i + 1, n),
            dict(options),
            key=f"lfdrr-bake-{i + 1}-of-{n}-{token}",
            pure=False,
            retries=retries,
        )
        for i in range(n)
    ]
    if progress:
        from distributed import progress as dask_progress

        dask_progress(futures)
    client.gather(futures)
    client.submit(_finish, store_path, key=f"lfdrr-finish-{token}", pure=False).result()
    return lfdrr.LightField.open(store_path, ct_path) if open else None


# ---------------------------------------------------------------------------------------------
# Datasets


class DatasetReport(dict):
    """What ``dataset`` did: ``chunks_total``, ``chunks_rendered`` (this call),
    ``chunks_kept`` (already written by an earlier call), ``drrs_rendered``, ``seconds``,
    ``methods`` (per CT: "lightfield" or "raymarch"), ``fields`` (per CT: the store used, or
    None) and ``store``."""

    def __getattr__(self, name: str) -> Any:
        try:
            return self[name]
        except KeyError as e:
            raise AttributeError(name) from e


_GEOMETRY_KEYS = (
    "sad_mm",
    "sid_mm",
    "pixels",
    "field_mm",
    "pitch_mm",
    "principal_offset_mm",
    "gantry_deg",
    "isocenter_mm",
)


def _geometry_dict(geometry: Any) -> Dict[str, Any]:
    """A Geometry (or a dict of its arguments) as the JSON-able arguments that remake it."""
    if geometry is None:
        geometry = lfdrr.Geometry()
    if isinstance(geometry, Mapping):
        geometry = lfdrr.Geometry(**geometry)
    if not isinstance(geometry, lfdrr.Geometry):
        raise TypeError("geometry: give an lfdrr.Geometry or a dict of its arguments")
    out: Dict[str, Any] = {}
    for k in _GEOMETRY_KEYS:
        v = getattr(geometry, k)
        if k == "field_mm" and geometry.pitch_mm is not None:
            continue
        out[k] = list(v) if isinstance(v, tuple) else v
    return out


def _poses_for(poses: Any, n_ct: int) -> np.ndarray:
    """``[n_ct, n_pose, 6]`` float64 from one pose table for all CTs, one per CT, or a sampler
    ``f(ct_index) -> [n_pose, 6]``."""
    if callable(poses):
        tables = [np.asarray(poses(i), dtype=np.float64) for i in range(n_ct)]
        if len({t.shape for t in tables}) != 1:
            raise ValueError("poses: the sampler must give every CT the same number of poses")
        out = np.stack(tables)
    else:
        out = np.asarray(poses, dtype=np.float64)
        if out.ndim == 2:
            out = np.broadcast_to(out, (n_ct,) + out.shape).copy()
    if out.ndim != 3 or out.shape[0] != n_ct or out.shape[2] != 6 or out.shape[1] == 0:
        raise ValueError(
            f"poses: shape {out.shape}: give [n_pose, 6], [n_ct, n_pose, 6] or a sampler "
            "f(ct_index) -> [n_pose, 6]"
        )
    if not np.all(np.isfinite(out)):
        raise ValueError("poses: every value must be finite")
    return out


def _open_store(
    path: str, attributes: Dict[str, Any], shape: tuple, chunk_poses: int, poses: np.ndarray
) -> Any:
    """Creates the dataset store, or opens the one a killed run left (the same attributes)."""
    import zarr

    n_ct, n_pose, rows, cols = shape
    n_chunks = -(-n_pose // chunk_poses)
    if pathlib.Path(path, "zarr.json").is_file():
        group = zarr.open_group(path, mode="r+")
        found = dict(group.attrs)
        if found != attributes:
            differ = sorted(k for k in set(found) | set(attributes) if found.get(k) != attributes.get(k))
            raise ValueError(
                f"{path}: a dataset of other settings is here (attributes {differ} differ): "
                "give another store, or remove it"
            )
        return group
    group = zarr.open_group(path, mode="w-", attributes=attributes)
    group.create_array(
        "drrs",
        shape=shape,
        chunks=(1, chunk_poses, rows, cols),
        dtype="float32",
        dimension_names=("ct", "pose", "row", "col"),
        fill_value=np.nan,
    )
    group.create_array(
        "poses", data=poses, chunks=(1, n_pose, 6), dimension_names=("ct", "pose", "dof")
    )
    # One chunk per (CT, pose chunk), set once that chunk's DRRs are written: what a rerun
    # skips.
    group.create_array(
        "done",
        shape=(n_ct, n_chunks),
        chunks=(1, 1),
        dtype="uint8",
        fill_value=0,
        dimension_names=("ct", "chunk"),
    )
    return group


# Per worker process: opened fields and read CTs, reused by the next chunk of the same CT.
_OPENED: Dict[str, Any] = {}


def _source(ct: str, field: Optional[str], device: str) -> Any:
    key = f"{field or ct}|{device}"
    if key not in _OPENED:
        if len(_OPENED) >= 4:
            _OPENED.pop(next(iter(_OPENED)))
        _OPENED[key] = (
            lfdrr.LightField.open(field, ct, device=device) if field else lfdrr.read_ct(ct)
        )
    return _OPENED[key]


def _render_chunk(job: Dict[str, Any], _after: Any = None) -> int:
    import zarr

    group = zarr.open_group(job["store"], mode="r+")
    c, k, size = job["ct_index"], job["chunk"], job["chunk_poses"]
    poses = np.asarray(group["poses"][c, k * size : (k + 1) * size])
    geometry = lfdrr.Geometry(**job["geometry"])
    src = _source(job["ct"], job["field"], job["device"])
    options = dict(quantity=job["quantity"], mu_water=job["mu_water"], **job["beam"])
    if job["field"]:
        drrs = src.render(poses, geometry, **options)
    else:
        drrs = lfdrr.render(src, poses, geometry, step_vox=job["step_vox"], **options)
    group["drrs"][c, k * size : k * size + len(poses)] = drrs
    group["done"][c, k] = 1
    return len(poses)


def _bake_field(ct: str, field: str, options: Dict[str, Any]) -> str:
    lfdrr.bake(ct, field, mode="resume", progress=False, **options)
    return field


def _ct_identity(ct: str) -> Dict[str, Any]:
    vol = lfdrr.read_ct(ct)
    return {"path": ct, "content_hash": vol.content_hash(), "shape": list(vol.shape)}


def dataset(
    cts: Sequence[Union[PathLike, "lfdrr.Volume"]],
    poses: Union[np.ndarray, Sequence, Callable[[int], Any]],
    store: PathLike,
    *,
    client: Any = None,
    geometry: Any = None,
    method: str = "lightfield",
    fields: Optional[PathLike] = None,
    bake_options: Optional[Dict[str, Any]] = None,
    chunk_poses: int = 32,
    quantity: str = "line-integral",
    mu_water: float = 0.02,
    energy_kev: Optional[float] = None,
    spectrum: Optional[str] = None,
    step_vox: float = 0.5,
    device: str = "auto",
    progress: bool = True,
    retries: int = 2,
) -> DatasetReport:
    """Renders DRRs of every CT of ``cts`` at ``poses`` into the Zarr v3 store ``store``:
    ``drrs [n_ct, n_pose, rows, cols]`` float32 (chunks of one CT and ``chunk_poses`` poses),
    ``poses [n_ct, n_pose, 6]`` and ``done [n_ct, n_chunks]`` (1 once a chunk is written); its
    attributes hold the geometry, the quantity and beam, each CT's path, content hash and
    method, and the light fields used.

    ``poses``: one ``[n_pose, 6]`` table for every CT, ``[n_ct, n_pose, 6]``, or a sampler
    ``f(ct_index) -> [n_pose, 6]`` (called on the client). ``geometry``: an ``lfdrr.Geometry``
    (or a dict of its arguments); its ``None``s are the CT's or field's defaults. ``method``:
    "lightfield" (each CT's field ``fields/<content hash>.zarr``, baked by a worker with
    ``bake_options`` when it is not there, reused when it is: ``lfdrr.bake(mode="resume")``
    refuses one of other settings), "raymarch" (the GPU ray-march, ``step_vox``), or "auto"
    (the light field for a CT with at least 200 poses, where the bake pays off on this
    project's measurements: docs/scale.md; the ray-march below). ``fields``: the folder of the
    fields (default ``<store>.fields``). ``quantity``, ``mu_water``, ``energy_kev``,
    ``spectrum``: as ``LightField.render``'s. ``device``: the light field's renderer.

    Resumable: a rerun with the same arguments (after a killed worker or client) renders only
    the chunks whose ``done`` flag is not set; a store of other settings is refused. A worker
    that dies has its chunk rerun elsewhere (``retries``). ``progress``: a progress bar of the
    chunks on the client. Returns a ``DatasetReport``."""
    import time

    client = _client(client)
    ct_paths = [_path(ct, f"cts[{i}]") for i, ct in enumerate(cts)]
    if not ct_paths:
        raise ValueError("cts: give at least one CT")
    if method not in ("lightfield", "raymarch", "auto"):
        raise ValueError(f"method: {method!r} is not one of lightfield, raymarch, auto")
    if not isinstance(chunk_poses, int) or chunk_poses < 1:
        raise ValueError(f"chunk_poses: {chunk_poses!r}: give a number >= 1")
    table = _poses_for(poses, len(ct_paths))
    n_pose = table.shape[1]
    geo = _geometry_dict(geometry)
    cols, rows = lfdrr.Geometry(**geo).pixels
    store_path = os.fspath(store)
    fields_dir = os.fspath(fields) if fields is not None else store_path + ".fields"
    beam = {k: v for k, v in (("energy_kev", energy_kev), ("spectrum", spectrum)) if v is not None}
    bake_options = dict(bake_options or {})
    t0 = time.perf_counter()

    identities = client.gather([client.submit(_ct_identity, p, pure=False) for p in ct_paths])
    methods = [
        ("lightfield" if n_pose >= 200 else "raymarch") if method == "auto" else method
        for _ in ct_paths
    ]
    field_paths = [
        os.path.join(fields_dir, f"{ident['content_hash']}.zarr") if m == "lightfield" else None
        for ident, m in zip(identities, methods)
    ]
    attributes = {
        "format": DATASET_FORMAT,
        "lfdrr_version": lfdrr.__version__,
        "geometry": geo,
        "quantity": quantity,
        "mu_water": mu_water,
        "beam": {k: v for k, v in beam.items()},
        "step_vox": step_vox,
        "chunk_poses": chunk_poses,
        "bake_options": json.loads(json.dumps(bake_options)),
        "cts": [
            dict(ident, method=m, field=f) for ident, m, f in zip(identities, methods, field_paths)
        ],
    }
    group = _open_store(store_path, attributes, (len(ct_paths), n_pose, rows, cols), chunk_poses, table)
    if not np.array_equal(np.asarray(group["poses"][:]), table):
        raise ValueError(f"{store_path}: a dataset of other poses is here: give another store")
    done = np.asarray(group["done"][:])

    futures = []
    for c, (ct, field) in enumerate(zip(ct_paths, field_paths)):
        todo = [k for k in range(done.shape[1]) if not done[c, k]]
        if not todo:
            continue
        baked = None
        if field is not None:
            os.makedirs(fields_dir, exist_ok=True)
            baked = client.submit(
                _bake_field, ct, field, bake_options, pure=False, retries=retries
            )
        for k in todo:
            job = {
                "store": store_path,
                "ct": ct,
                "ct_index": c,
                "chunk": k,
                "chunk_poses": chunk_poses,
                "field": field,
                "geometry": geo,
                "quantity": quantity,
                "mu_water": mu_water,
                "beam": beam,
                "step_vox": step_vox,
                "device": device,
            }
            futures.append(client.submit(_render_chunk, job, baked, pure=False, retries=retries))
    if progress and futures:
        from distributed import progress as dask_progress

        dask_progress(futures)
    rendered = sum(client.gather(futures))
    return DatasetReport(
        store=store_path,
        chunks_total=int(done.size),
        chunks_rendered=len(futures),
        chunks_kept=int(done.size) - len(futures),
        drrs_rendered=int(rendered),
        seconds=time.perf_counter() - t0,
        methods=methods,
        fields=field_paths,
    )
