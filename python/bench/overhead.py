"""What the Python layer costs: `LightField.render` of one 512^2 DRR, timed from Python, against
the library's own render time inside the same call (`LightField.last_render_seconds`), and
whole processes as a user would time them (`python -c` against `lfdrr render --lf`, both
loading the same field and rendering 1 and 41 poses: the marginal cost per DRR).

Writes a Markdown table (machine and adapter named) to --out (default docs/results/python-bench.md).

    python python/bench/overhead.py [--field F.zarr] [--lfdrr target/release/lfdrr]
"""

import argparse
import datetime
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np

import lfdrr
from machine import cpu_name


def best_of(n, f):
    out = []
    for _ in range(n):
        t = time.perf_counter()
        f()
        out.append(time.perf_counter() - t)
    return min(out)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--field", help="a baked field (default: bake the phantom, 32 MiB f16)")
    ap.add_argument("--lfdrr", default="target/release/lfdrr", help="the CLI to compare with")
    ap.add_argument("--calls", type=int, default=40)
    ap.add_argument("--out", default="docs/results/python-bench.md")
    a = ap.parse_args()

    tmp = tempfile.mkdtemp(prefix="lfdrr-bench-")
    field_path = a.field
    if field_path is None:
        field_path = os.path.join(tmp, "phantom.zarr")
        lfdrr.bake(lfdrr.Volume.phantom(2.0), field_path, budget="32MiB", progress=False)
    lf = lfdrr.LightField.open(field_path)
    g = lfdrr.Geometry(pixels=512)
    rng = np.random.default_rng(7)
    poses = np.concatenate([rng.uniform(-4, 4, (a.calls, 3)), rng.uniform(-8, 8, (a.calls, 3))], 1)
    lf.render(poses[0], g)  # warm: pipelines, buffers

    walls, libs = [], []
    for p in poses:
        t = time.perf_counter()
        lf.render(p, g)
        walls.append(time.perf_counter() - t)
        libs.append(lf.last_render_seconds)
    wall, lib = statistics.median(walls), statistics.median(libs)
    over = [(w - l) / l for w, l in zip(walls, libs)]

    rows = [
        ("`LightField.render`, one 512² DRR, wall time in Python (median)", f"{wall * 1e3:.2f} ms"),
        ("the library's render inside the same call (median)", f"{lib * 1e3:.2f} ms"),
        ("Python overhead per call (median of (wall - library) / library)",
         f"{100 * statistics.median(over):.1f} %"),
        ("Python overhead per call, 90th percentile", f"{100 * np.percentile(over, 90):.1f} %"),
    ]

    # Whole processes: the marginal cost of a DRR in a new process, both ways.
    poses_file = os.path.join(tmp, "poses.txt")
    np.savetxt(poses_file, poses[:41] if len(poses) >= 41 else np.resize(poses, (41, 6)),
               delimiter=",")
    one_file = os.path.join(tmp, "one.txt")
    np.savetxt(one_file, poses[:1], delimiter=",")
    script = (
        "import sys, numpy as np, lfdrr\n"
        "lf = lfdrr.LightField.open(sys.argv[1])\n"
        "p = np.loadtxt(sys.argv[2], delimiter=',', ndmin=2)\n"
        "np.save(sys.argv[3], lf.render(p, lfdrr.Geometry(pixels=512)))\n"
    )
    out_npy = os.path.join(tmp, "out.npy")

    def py(poses_path):
        subprocess.run([sys.executable, "-c", script, field_path, poses_path, out_npy], check=True)

    t1 = best_of(3, lambda: py(one_file))
    t41 = best_of(3, lambda: py(poses_file))
    rows.append(("whole `python` process: marginal ms per 512² DRR ((t41 - t1) / 40, best of 3)",
                 f"{(t41 - t1) / 40 * 1e3:.1f} ms (t1 {t1:.2f} s)"))
    if os.path.exists(a.lfdrr):
        def cli(poses_path):
            subprocess.run([a.lfdrr, "render", "--lf", field_path, "--poses", poses_path,
                            "--pixels", "512", "--out", os.path.join(tmp, "cli.npy")],
                           check=True, capture_output=True)

        c1 = best_of(3, lambda: cli(one_file))
        c41 = best_of(3, lambda: cli(poses_file))
        rows.append(("whole `lfdrr render --lf` process: marginal ms per 512² DRR",
                     f"{(c41 - c1) / 40 * 1e3:.1f} ms (t1 {c1:.2f} s)"))
        same = np.array_equal(np.load(out_npy), np.load(os.path.join(tmp, "cli.npy")))
        rows.append(("the 41 DRRs of both processes bitwise equal", str(same)))
    else:
        rows.append(("whole `lfdrr render --lf` process", f"not run: no {a.lfdrr}"))

    text = [
        "# Python overhead",
        "",
        f"Written by `python {' '.join(sys.argv)}` on "
        f"{datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC "
        f"(lfdrr {lfdrr.__version__}, the extension of `{os.path.dirname(lfdrr.__file__)}`).",
        "",
        f"Machine: {cpu_name()}, {os.cpu_count()} cores; adapter: {lfdrr.adapter()};",
        f"Python {platform.python_version()}, lfdrr {lfdrr.__version__}; field: "
        f"{lf.info['parameterization']}, {lf.info['sample_type']}, "
        f"{lf.info['bytes_on_disk'] / 2**20:.1f} MiB on disk; {a.calls} calls.",
        "",
        "| measure | value |",
        "|---|---|",
    ] + [f"| {k} | {v} |" for k, v in rows]
    os.makedirs(os.path.dirname(a.out) or ".", exist_ok=True)
    with open(a.out, "w") as f:
        f.write("\n".join(text) + "\n")
    print("\n".join(text))


if __name__ == "__main__":
    main()
