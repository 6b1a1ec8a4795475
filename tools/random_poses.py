#!/usr/bin/env python3
"""Random valid poses of the reference space for the timing scripts (time-lf-devices.sh,
time-vs-plastimatch.sh, gpu-bench.sh): rotations up to 4 deg per axis, translations up to 15 mm,
seed 12, one rx,ry,rz,tx,ty,tz per line. Writes PREFIX{N}.txt for each N, the first N of the same
sequence (so every script and count times the same poses).

    tools/random_poses.py PREFIX N [N ...]
"""
import random
import sys

prefix, counts = sys.argv[1], [int(n) for n in sys.argv[2:]]
if not counts or min(counts) < 1:
    sys.exit("usage: random_poses.py PREFIX N [N ...] (N >= 1)")
random.seed(12)
poses = [",".join(f"{v:.3f}" for v in [random.uniform(-4, 4) for _ in range(3)]
                  + [random.uniform(-15, 15) for _ in range(3)]) for _ in range(max(counts))]
for n in counts:
    with open(f"{prefix}{n}.txt", "w") as f:
        f.write("\n".join(poses[:n]) + "\n")
