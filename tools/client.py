#!/usr/bin/env python3
"""A registration-style client of `lfdrr serve` (requests + numpy only).

Renders a target DRR at a hidden pose, then searches for that pose by coordinate descent on the
normalized cross-correlation, one DRR per step, 200 DRRs in all, and prints the request latency
p50/p99 and the pose found -- the same loop as crates/lfdrr-service/examples/registration_loop.rs.

    lfdrr serve --field chest.zarr &
    python3 tools/client.py --url http://127.0.0.1:8765 --field chest
"""

import argparse
import sys
import time

import numpy as np
import requests


def render(session, url, field, pose, pixels, latencies):
    """One DRR as a float32 array (rows, cols), or None if the pose is outside the space (422)."""
    body = {
        "field": field,
        "pose": [float(v) for v in pose],
        "format": "f32",
        "detector": {"pixels": [pixels, pixels], "field_mm": [200.0, 200.0]},
    }
    for _ in range(5):  # a busy service answers 503 with Retry-After: wait and retry
        t = time.perf_counter()
        r = session.post(f"{url}/v1/drr", json=body, timeout=60)
        if r.status_code != 503:
            break
        time.sleep(float(r.headers.get("Retry-After", 1)))
    latencies.append((time.perf_counter() - t) * 1e3)
    if r.status_code == 422:
        return None
    if r.status_code != 200:
        raise RuntimeError(f"{r.status_code}: {r.text}")
    rows, cols = int(r.headers["X-Height"]), int(r.headers["X-Width"])
    return np.frombuffer(r.content, dtype="<f4").reshape(rows, cols)


def ncc(a, b):
    a = a.astype(np.float64) - a.mean()
    b = b.astype(np.float64) - b.mean()
    return float((a * b).sum() / max(np.sqrt((a * a).sum() * (b * b).sum()), 1e-30))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--url", default="http://127.0.0.1:8765")
    ap.add_argument("--field", help="field name (default: the first loaded)")
    ap.add_argument("--renders", type=int, default=200)
    ap.add_argument("--pixels", type=int, default=256)
    ap.add_argument("--target", default="2.3,-1.7,0.9,4.4,-3.1,5.6", help="hidden pose rx,ry,rz,tx,ty,tz (deg, mm)")
    a = ap.parse_args()
    target = np.array([float(v) for v in a.target.split(",")])
    if target.size != 6:
        sys.exit("--target: six numbers")
    s = requests.Session()
    field = a.field or s.get(f"{a.url}/v1/fields", timeout=10).json()["fields"][0]["name"]
    lat = []
    t0 = time.perf_counter()
    goal = render(s, a.url, field, target, a.pixels, lat)
    if goal is None:
        sys.exit("the target pose is outside the field's space")
    pose = np.zeros(6)
    best = ncc(render(s, a.url, field, pose, a.pixels, lat), goal)
    step = np.array([2.0, 2.0, 2.0, 4.0, 4.0, 4.0])
    while len(lat) < a.renders:
        improved = False
        for k in range(6):
            for d in (1.0, -1.0):
                if len(lat) >= a.renders:
                    break
                p = pose.copy()
                p[k] += d * step[k]
                img = render(s, a.url, field, p, a.pixels, lat)
                if img is not None:
                    v = ncc(img, goal)
                    if v > best:
                        best, pose, improved = v, p, True
                        break
        if not improved:
            step *= 0.5
    wall = time.perf_counter() - t0
    p50, p99 = np.percentile(lat, [50, 99])
    print(
        f"{len(lat)} DRRs ({a.pixels}x{a.pixels}) of `{field}` in {wall:.2f} s: "
        f"latency p50 {p50:.2f} ms, p99 {p99:.2f} ms, {len(lat) / wall:.1f} DRR/s"
    )
    print(f"target {target.tolist()}\nfound  {np.round(pose, 3).tolist()} (NCC {best:.6f})")


if __name__ == "__main__":
    main()
