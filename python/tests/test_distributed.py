"""lfdrr.distributed on a real Dask cluster (a LocalCluster of 2 worker processes, each with
its own GPU device): a sharded bake byte-identical to a bake in one process, a dataset of 3 CTs
x 50 poses equal to the same renders made one by one, a worker killed in the middle of a
dataset and the dataset still complete and equal, a rerun that renders only what is missing."""

import os
import pathlib
import signal
import threading
import time

import numpy as np
import pytest
import zarr
from distributed import Client, LocalCluster

import lfdrr
import lfdrr.distributed as ld
from conftest import blob_ct, write_mha

BAKE = dict(budget="1MiB", sample="u16", block_samples=20000)
GEOMETRY = dict(pixels=24, field_mm=180.0)


@pytest.fixture(scope="module")
def client(adapter):
    cluster = LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
    )
    c = Client(cluster)
    yield c
    c.close()
    cluster.close()


@pytest.fixture(scope="module")
def cts(tmp_path_factory):
    """Three small CTs that differ (the blob shifted and scaled), as MetaImage files."""
    d = tmp_path_factory.mktemp("cts")
    out = []
    for n in range(3):
        hu = np.roll(blob_ct(), 2 * n, axis=2)
        hu[hu > 500] = 700 + 100 * n
        p = d / f"ct{n}.mha"
        write_mha(p, hu, (6.0, 7.0, 8.0), (-81.0, -66.5, -92.0), np.eye(3))
        out.append(p)
    return out


def files(root):
    root = pathlib.Path(root)
    return {
        str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()
    }


def poses(n, seed):
    rng = np.random.default_rng(seed)
    return np.concatenate(
        [rng.uniform(-4, 4, (n, 3)), rng.uniform(-8, 8, (n, 3))], axis=1
    )


def test_sharded_bake_is_byte_identical(client, cts, tmp_path):
    one = tmp_path / "one.zarr"
    lfdrr.bake(cts[0], one, progress=False, **BAKE)
    lf = ld.bake(cts[0], tmp_path / "sharded.zarr", client=client, shards=3, progress=False, **BAKE)
    assert len(files(one)) > 20 and files(one) == files(tmp_path / "sharded.zarr")
    assert lf.info["total_samples"] > 3 * BAKE["block_samples"]
    # Run again with mode="resume": the finished store is kept as it is.
    ld.bake(cts[0], tmp_path / "sharded.zarr", client=client, shards=2, progress=False,
            mode="resume", **BAKE)
    assert files(one) == files(tmp_path / "sharded.zarr")


def test_shards_of_another_bake_are_refused(cts, tmp_path):
    store = tmp_path / "f.zarr"
    assert lfdrr.bake(cts[0], store, shard=(1, 2), progress=False, **BAKE) is None
    with pytest.raises(lfdrr.FormatError, match=r"shard 2/2: this store is another bake's"):
        lfdrr.bake(cts[0], store, shard="2/2", step_vox=0.25, progress=False, **BAKE)
    with pytest.raises(lfdrr.FormatError, match=r"cannot finish: \d+ of \d+ blocks missing"):
        lfdrr.finish_bake(store)
    with pytest.raises(ValueError, match="1 <= I <= N"):
        lfdrr.bake(cts[0], store, shard=(3, 2), progress=False, **BAKE)
    lfdrr.bake(cts[0], store, shard=(2, 2), progress=False, **BAKE)
    assert lfdrr.finish_bake(store, cts[0]).info["total_samples"] > 0


def one_by_one(cts, table, fields):
    geo = lfdrr.Geometry(**GEOMETRY)
    out = []
    for c, ct in enumerate(cts):
        if fields[c] is None:
            out.append(lfdrr.render(ct, table[c], geo))
        else:
            out.append(lfdrr.LightField.open(fields[c], ct).render(table[c], geo))
    return np.stack(out)


def test_dataset_equals_renders_one_by_one(client, cts, tmp_path):
    store = tmp_path / "data.zarr"
    table = poses(50, 1)
    rep = ld.dataset(cts, table, store, client=client, geometry=GEOMETRY, bake_options=BAKE,
                     chunk_poses=16, progress=False)
    assert rep.chunks_total == 3 * 4 and rep.chunks_rendered == 12 and rep.drrs_rendered == 150
    g = zarr.open_group(store, mode="r")
    drrs = np.asarray(g["drrs"][:])
    assert drrs.shape == (3, 50, 24, 24) and np.isfinite(drrs).all()
    assert np.array_equal(np.asarray(g["poses"][:]), np.broadcast_to(table, (3, 50, 6)))
    assert [ct["content_hash"] for ct in g.attrs["cts"]] == [
        lfdrr.read_ct(p).content_hash() for p in cts
    ]
    want = one_by_one(cts, np.broadcast_to(table, (3, 50, 6)), rep.fields)
    assert np.array_equal(drrs, want), float(np.abs(drrs - want).max())
    assert drrs.sum() > 100  # real images, not zeros
    # A rerun renders nothing; with chunks forgotten, only those.
    assert ld.dataset(cts, table, store, client=client, geometry=GEOMETRY, bake_options=BAKE,
                      chunk_poses=16, progress=False).chunks_rendered == 0
    done = zarr.open_array(store / "done", mode="r+")
    done[1, 2] = 0
    done[2, 0] = 0
    again = ld.dataset(cts, table, store, client=client, geometry=GEOMETRY,
                       bake_options=BAKE, chunk_poses=16, progress=False)
    assert again.chunks_rendered == 2 and again.drrs_rendered == 32
    assert np.array_equal(np.asarray(zarr.open_group(store, mode="r")["drrs"][:]), want)
    # Other settings into the same store are refused.
    with pytest.raises(ValueError, match="other settings"):
        ld.dataset(cts, table, store, client=client, geometry=dict(pixels=32),
                   bake_options=BAKE, chunk_poses=16, progress=False)


def test_dataset_by_raymarch_per_pose_sampler(client, cts, tmp_path):
    store = tmp_path / "rm.zarr"
    rep = ld.dataset(cts[:2], lambda c: poses(20, 10 + c), store, client=client,
                     geometry=GEOMETRY, method="auto", chunk_poses=8, progress=False)
    assert rep.methods == ["raymarch", "raymarch"] and rep.fields == [None, None]
    table = np.stack([poses(20, 10), poses(20, 11)])
    drrs = np.asarray(zarr.open_group(store, mode="r")["drrs"][:])
    assert np.array_equal(drrs, one_by_one(cts[:2], table, [None, None]))


def test_a_worker_killed_mid_dataset(client, cts, tmp_path):
    store = tmp_path / "killed.zarr"
    table = poses(50, 2)
    pids = client.run(os.getpid)
    result = {}

    def run():
        result["rep"] = ld.dataset(cts, table, store, client=client, geometry=GEOMETRY,
                                   bake_options=BAKE, chunk_poses=5, progress=False)

    t = threading.Thread(target=run)
    t.start()
    # Kill one worker once the first chunks are written (the others still to do).
    deadline = time.time() + 300
    killed = None
    while time.time() < deadline and killed is None:
        done_path = store / "done"
        if done_path.exists():
            done = np.asarray(zarr.open_array(done_path, mode="r")[:])
            if 0 < done.sum() < done.size - 5:
                killed = next(iter(pids.values()))
                os.kill(killed, signal.SIGKILL)
        time.sleep(0.05)
    t.join(600)
    assert killed is not None, "the dataset finished before a worker could be killed"
    assert killed not in client.run(os.getpid).values(), "the nanny started a new worker"
    rep = result["rep"]
    g = zarr.open_group(store, mode="r")
    assert np.asarray(g["done"][:]).all()
    drrs = np.asarray(g["drrs"][:])
    assert np.array_equal(drrs, one_by_one(cts, np.broadcast_to(table, (3, 50, 6)), rep.fields))


def test_lfdrr_dataset_writes_the_same_store(client, cts, tmp_path, cli):
    """The CLI's writer of the format (`lfdrr dataset`, Rust) and this one (zarr-python): the
    same DRRs, poses and flags for the same CTs, poses, geometry and bake options."""
    import subprocess

    table = poses(10, 5)
    pose_file = tmp_path / "poses.txt"
    np.savetxt(pose_file, table, fmt="%.17g", delimiter=",")
    out = tmp_path / "cli.zarr"
    args = [str(cli), "dataset", "--ct", str(cts[0]), "--ct", str(cts[1]), "--poses",
            str(pose_file), "--pixels", "24", "--field", "180", "--budget", "1MiB",
            "--chunk-poses", "4", "--out", str(out)]
    p = subprocess.run(args, capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    ld.dataset(cts[:2], table, tmp_path / "py.zarr", client=client, geometry=GEOMETRY,
               bake_options=dict(budget="1MiB"), chunk_poses=4, progress=False)
    a, b = zarr.open_group(out, mode="r"), zarr.open_group(tmp_path / "py.zarr", mode="r")
    assert a.attrs["format"] == b.attrs["format"] == "lfdrr-dataset-1"
    for name in ("drrs", "poses", "done"):
        x, y = np.asarray(a[name][:]), np.asarray(b[name][:])
        assert x.shape == y.shape and x.dtype == y.dtype, name
        assert np.array_equal(x, y), name
    assert [c["content_hash"] for c in a.attrs["cts"]] == [c["content_hash"] for c in b.attrs["cts"]]


def test_bad_arguments_are_named(client, cts, tmp_path):
    with pytest.raises(ValueError, match="poses: shape"):
        ld.dataset(cts, np.zeros((4, 5)), tmp_path / "x.zarr", client=client, progress=False)
    with pytest.raises(ValueError, match="method"):
        ld.dataset(cts, poses(3, 0), tmp_path / "x.zarr", client=client, method="siddon")
    with pytest.raises(TypeError, match="in memory"):
        ld.bake(lfdrr.Volume.phantom(), tmp_path / "p.zarr", client=client)
    with pytest.raises(TypeError, match="shards=N"):
        ld.bake(cts[0], tmp_path / "p.zarr", client=client, shard=(1, 2))
