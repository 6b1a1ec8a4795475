"""Light fields on S3-compatible object storage from Python, against a real S3 server (moto's
server mode, started here): ``lfdrr.bake`` to ``s3://``, ``LightField.open`` from it, the DRRs
equal bit for bit to the same field's on a local disk; zarr-python reads the store through its
own S3 support (s3fs); a sharded bake on a Dask cluster into the bucket."""

import os
import socket
import subprocess
import sys
import time

import numpy as np
import pytest
import zarr

import lfdrr

BAKE = dict(budget="1MiB", sample="u16", block_samples=20000, progress=False)


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def s3():
    """A moto S3 server, the standard AWS variables pointing at it, and a bucket `fields`."""
    port = free_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "moto.server", "-H", "127.0.0.1", "-p", str(port)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    endpoint = f"http://127.0.0.1:{port}"
    env = {
        "AWS_ENDPOINT_URL": endpoint,
        "AWS_ACCESS_KEY_ID": "testing",
        "AWS_SECRET_ACCESS_KEY": "testing",
        "AWS_REGION": "us-east-1",
    }
    saved = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    deadline = time.time() + 60
    while True:
        try:
            socket.create_connection(("127.0.0.1", port), timeout=1).close()
            break
        except OSError:
            assert time.time() < deadline, "moto did not start"
            time.sleep(0.1)
    import boto3

    client = boto3.client("s3", endpoint_url=endpoint)
    client.create_bucket(Bucket="fields")
    yield {"endpoint": endpoint, "client": client}
    proc.kill()
    proc.wait()
    for k, v in saved.items():
        if v is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = v


def poses(n, seed):
    rng = np.random.default_rng(seed)
    return np.concatenate([rng.uniform(-4, 4, (n, 3)), rng.uniform(-8, 8, (n, 3))], axis=1)


def test_bake_to_s3_and_render_from_it(s3, ct_files, tmp_path, adapter):
    ct = ct_files["plain"][0]
    local = lfdrr.bake(ct, tmp_path / "f.zarr", **BAKE)
    remote = lfdrr.bake(ct, "s3://fields/py/f.zarr", **BAKE)
    assert str(remote.path) == "s3://fields/py/f.zarr"
    geo = lfdrr.Geometry(pixels=40)
    p = poses(12, 3)
    a, b = local.render(p, geo), remote.render(p, geo)
    assert a.sum() > 10 and np.array_equal(a, b)
    reopened = lfdrr.LightField.open("s3://fields/py/f.zarr", ct)
    assert np.array_equal(reopened.render(p, geo), a)
    assert reopened.info["bytes_on_disk"] == local.info["bytes_on_disk"]
    # mode="resume" keeps it; a missing store is FileNotFoundError, as on a disk.
    lfdrr.bake(ct, "s3://fields/py/f.zarr", mode="resume", **BAKE)
    with pytest.raises(FileNotFoundError, match="s3://fields/py/none.zarr"):
        lfdrr.LightField.open("s3://fields/py/none.zarr")
    with pytest.raises(ValueError, match="s3://BUCKET/KEY"):
        lfdrr.LightField.open("s3://fields")


def test_zarr_python_reads_the_s3_store(s3, ct_files, tmp_path):
    ct = ct_files["plain"][0]
    local = tmp_path / "z.zarr"
    lfdrr.bake(ct, local, **BAKE)
    lfdrr.bake(ct, "s3://fields/py/z.zarr", **BAKE)
    opts = {"endpoint_url": s3["endpoint"], "key": "testing", "secret": "testing"}
    remote = zarr.open_group("s3://fields/py/z.zarr", mode="r", storage_options=opts)
    here = zarr.open_group(local, mode="r")
    assert dict(remote.attrs) == dict(here.attrs)
    assert remote.attrs["format"] == "lfdrr-lightfield-2"
    for name in ("samples", "windows", "blocks", "digests"):
        assert np.array_equal(np.asarray(remote[name][:]), np.asarray(here[name][:])), name


def test_a_sharded_bake_on_dask_into_s3(s3, ct_files, tmp_path):
    from distributed import Client, LocalCluster

    import lfdrr.distributed as ld

    ct = ct_files["plain"][0]
    local = lfdrr.bake(ct, tmp_path / "one.zarr", **BAKE)
    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                           dashboard_address=None)
    try:
        with Client(cluster) as client:
            lf = ld.bake(ct, "s3://fields/py/sharded.zarr", client=client, shards=3,
                         progress=False, **{k: v for k, v in BAKE.items() if k != "progress"})
    finally:
        cluster.close()
    geo = lfdrr.Geometry(pixels=32)
    assert np.array_equal(lf.render(poses(6, 4), geo), local.render(poses(6, 4), geo))
    keys = lambda prefix: sorted(  # noqa: E731
        o["Key"][len(prefix):]
        for page in s3["client"].get_paginator("list_objects_v2").paginate(
            Bucket="fields", Prefix=prefix)
        for o in page.get("Contents", [])
    )
    remote = keys("py/sharded.zarr/")
    here = sorted(str(p.relative_to(tmp_path / "one.zarr")) for p in (tmp_path / "one.zarr").rglob("*") if p.is_file())
    assert remote == here
    for k in remote:
        body = s3["client"].get_object(Bucket="fields", Key="py/sharded.zarr/" + k)["Body"].read()
        assert body == (tmp_path / "one.zarr" / k).read_bytes(), k
