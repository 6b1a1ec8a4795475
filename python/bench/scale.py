"""Dataset throughput on Dask: DRRs per second of `lfdrr.distributed.dataset` (512^2, a real CT)
with 1 and 2 worker processes, the light field (its bake included, then reused) against the
ray-march, the per-bake and per-DRR costs measured in one process, the number of DRRs per CT
from which the field pays off, and a projection for N workers from those costs.

Writes docs/scale.md's figures to --out (default docs/results/scale-bench.md), machine and
adapter named. Needs the release extension (`__build_profile__ == "release"`).

    python python/bench/scale.py --ct ../shared/data/chest_ct.nii.gz
"""

import argparse
import datetime
import os
import shutil
import statistics
import tempfile
import time

import numpy as np
import zarr
from distributed import Client, LocalCluster

import lfdrr
from machine import cpu_name
import lfdrr.distributed as ld


def random_poses(n, seed, rot_deg=5.0, trans_mm=10.0):
    """Poses inside the reference space (pd_max 20 mm, tau 10 deg)."""
    rng = np.random.default_rng(seed)
    return np.concatenate(
        [rng.uniform(-rot_deg, rot_deg, (n, 3)), rng.uniform(-trans_mm, trans_mm, (n, 3))], axis=1
    )


def rel_l2(a, b):
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


def in_process(ct, geo, budget, tmp, rm_poses, lf_poses):
    """Per-bake and per-DRR costs in this process, and the field's error against the ray-march."""
    field = os.path.join(tmp, "inproc.zarr")
    t = time.perf_counter()
    lfdrr.bake(ct, field, budget=budget, progress=False)
    bake_s = time.perf_counter() - t
    lf = lfdrr.LightField.open(field, ct)
    vol = lfdrr.read_ct(ct)
    lfdrr.render(vol, rm_poses[:1], geo)  # upload the CT once
    t = time.perf_counter()
    rm = lfdrr.render(vol, rm_poses, geo)
    rm_s = (time.perf_counter() - t) / len(rm_poses)
    lf.render(lf_poses[:4], geo)
    t = time.perf_counter()
    lf.render(lf_poses, geo)
    lf_s = (time.perf_counter() - t) / len(lf_poses)
    err = [rel_l2(lf.render(p[None], geo)[0], r) for p, r in zip(rm_poses, rm)]
    return {
        "bake_s": bake_s,
        "rm_s": rm_s,
        "lf_s": lf_s,
        "rel_l2_median": statistics.median(err),
        "rel_l2_max": max(err),
        "renderer": lf.info["renderer"],
        "field_mib": lf.info["bytes_on_disk"] / 2**20,
        "total_samples": lf.info["total_samples"],
    }


def timed_dataset(client, ct, poses, store, **kw):
    t = time.perf_counter()
    rep = ld.dataset([ct], poses, store, client=client, progress=False, **kw)
    wall = time.perf_counter() - t
    n = np.asarray(zarr.open_group(store, mode="r")["done"][:]).all()
    assert n, "every chunk written"
    return wall, rep


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ct", required=True)
    ap.add_argument("--budget", default="32MiB")
    ap.add_argument("--pixels", type=int, default=512)
    ap.add_argument("--lf-poses", type=int, default=400)
    ap.add_argument("--rm-poses", type=int, default=16)
    ap.add_argument("--workers", default="1,2")
    ap.add_argument("--out", default="docs/results/scale-bench.md")
    a = ap.parse_args()
    if lfdrr.__build_profile__ != "release":
        raise SystemExit("build the extension with `maturin develop --release` first")

    tmp = tempfile.mkdtemp(prefix="lfdrr-scale-")
    geo = dict(pixels=a.pixels)
    g = lfdrr.Geometry(**geo)
    lf_poses = random_poses(a.lf_poses, 1)
    rm_poses = random_poses(a.rm_poses, 2)
    base = in_process(a.ct, g, a.budget, tmp, rm_poses, lf_poses)
    adapter = lfdrr.adapter()
    rows = []
    for w in [int(x) for x in a.workers.split(",")]:
        cluster = LocalCluster(
            n_workers=w, threads_per_worker=1, processes=True, dashboard_address=None
        )
        client = Client(cluster)
        try:
            fields = os.path.join(tmp, f"fields-{w}")
            opts = dict(geometry=geo, bake_options=dict(budget=a.budget), fields=fields)
            lf_cold, rep = timed_dataset(
                client, a.ct, lf_poses, os.path.join(tmp, f"lf-{w}.zarr"),
                method="lightfield", chunk_poses=max(1, a.lf_poses // (4 * w)), **opts
            )
            lf_warm, _ = timed_dataset(
                client, a.ct, lf_poses, os.path.join(tmp, f"lf-warm-{w}.zarr"),
                method="lightfield", chunk_poses=max(1, a.lf_poses // (4 * w)), **opts
            )
            rm_wall, _ = timed_dataset(
                client, a.ct, rm_poses, os.path.join(tmp, f"rm-{w}.zarr"),
                method="raymarch", chunk_poses=max(1, a.rm_poses // (2 * w)), geometry=geo
            )
            got = np.asarray(zarr.open_group(os.path.join(tmp, f"lf-{w}.zarr"))["drrs"][0, :4])
            want = lfdrr.LightField.open(rep.fields[0], a.ct).render(lf_poses[:4], g)
            assert np.array_equal(got, want), "the dataset's DRRs are the field's"
        finally:
            client.close()
            cluster.close()
        rows.append((w, lf_cold, lf_warm, rm_wall))
        for d in (fields,):
            shutil.rmtree(d, ignore_errors=True)

    n_lf, n_rm = a.lf_poses, a.rm_poses
    pays_off = base["bake_s"] / max(base["rm_s"] - base["lf_s"], 1e-9)
    # The projection's costs: what one worker's dataset call took per bake and per DRR (the
    # store writes and the task overheads included), not the in-process figures.
    _, cold1, warm1, rm1 = rows[0]
    ds_bake_s = max(cold1 - warm1, 0.0)
    ds_lf_s, ds_rm_s = warm1 / n_lf, rm1 / n_rm
    ds_pays_off = ds_bake_s / max(ds_rm_s - ds_lf_s, 1e-9)
    now = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    lines = [
        "# Dataset throughput on Dask",
        "",
        f"Written by `python python/bench/scale.py --ct {a.ct}` on {now} (lfdrr "
        f"{lfdrr.__version__}, release extension).",
        "",
        f"Machine: {cpu_name()}, {os.cpu_count()} cores; adapter: {adapter}. Every worker is a "
        "process of a `LocalCluster` on this machine (one thread each, its own device on the "
        "same adapter): the workers share these cores with each other and with lavapipe.",
        "",
        f"CT: `{a.ct}`; DRRs {a.pixels}² float32 line integrals, poses uniform within ±5 deg and "
        f"±10 mm per axis (inside the reference space); light field: 2PP planned under {a.budget} "
        f"(f16, {base['field_mib']:.1f} MiB on disk, {base['total_samples']} samples), rendered "
        f"by lfdrr's {base['renderer']}; ray-march: the GPU ray-march at 0.5 voxel steps "
        "(`lfdrr.render`'s default).",
        "",
        "## Costs in one process",
        "",
        "| measure | value |",
        "|---|---|",
        f"| bake of the field (plan + bake + write) | {base['bake_s']:.1f} s |",
        f"| light-field DRR ({n_lf} poses in one call) | {1e3 * base['lf_s']:.2f} ms |",
        f"| ray-march DRR ({n_rm} poses in one call) | {1e3 * base['rm_s']:.0f} ms |",
        f"| per-DRR ratio, ray-march / light field | {base['rm_s'] / base['lf_s']:.0f}x |",
        f"| light field vs ray-march, rel L2 over the {n_rm} poses (median / max) | "
        f"{base['rel_l2_median']:.2e} / {base['rel_l2_max']:.2e} |",
        f"| DRRs per CT from which the field pays off (bake / (ray-march - field per DRR)) | "
        f"{pays_off:.0f} |",
        "",
        "## `lfdrr.distributed.dataset`, one CT",
        "",
        f"Wall time of the call (client to store, the cluster already up); the light field "
        f"renders {n_lf} poses, the ray-march {n_rm}.",
        "",
        "| workers | light field, bake included: s (DRR/s) | light field, field reused: s "
        "(DRR/s) | ray-march: s (DRR/s) |",
        "|---|---|---|---|",
    ]
    for w, cold, warm, rm in rows:
        lines.append(
            f"| {w} | {cold:.1f} ({n_lf / cold:.1f}) | {warm:.1f} ({n_lf / warm:.1f}) | "
            f"{rm:.1f} ({n_rm / rm:.2f}) |"
        )
    lines += [
        "",
        f"In the dataset with 1 worker: a bake costs {ds_bake_s:.1f} s (the first row's light "
        f"field minus the second's), a light-field DRR {1e3 * ds_lf_s:.1f} ms and a ray-march "
        f"DRR {1e3 * ds_rm_s:.0f} ms, the chunk's write to the store (zstd) and the task's "
        f"overhead included; the field pays off from {ds_pays_off:.0f} DRRs per CT.",
        "",
        "## Projection for N workers",
        "",
        "From the 1-worker dataset costs above, a dataset of C CTs x P poses on N workers, each "
        "with a device of its own, takes about `ceil(C / N) * (bake + P * per-DRR)` with the "
        "light field and `ceil(C / N) * P * per-ray-march-DRR` with the ray-march. Assumed: at "
        "least N CTs (one CT's chunks spread across workers, but its bake is one task), "
        "workers that do not share cores or a device (on this machine they share both, which "
        "is why 2 workers gain little), a store that takes the DRRs as fast as they come (a "
        "512² DRR is 1 MiB before compression), and this machine's per-bake and per-DRR costs "
        "(a GPU worker's are lower; scale them by a device's measured ratio, e.g. "
        "`tools/gpu-bench.sh`).",
        "",
        "| N | C x P | light field | ray-march |",
        "|---|---|---|---|",
    ]
    for n, c, p in [(1, 10, 1000), (8, 100, 1000), (64, 1000, 1000), (64, 1000, 10000)]:
        waves = -(-c // n)
        lf_h = waves * (ds_bake_s + p * ds_lf_s) / 3600
        rm_h = waves * p * ds_rm_s / 3600
        lines.append(f"| {n} | {c} x {p} | {lf_h:.2f} h | {rm_h:.1f} h |")
    lines.append("")
    os.makedirs(os.path.dirname(a.out) or ".", exist_ok=True)
    with open(a.out, "w") as f:
        f.write("\n".join(lines))
    print("\n".join(lines))
    shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
