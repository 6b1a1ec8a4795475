#!/bin/bash
# Whole-process timing of `lfdrr render --lf` on the GPU and the CPU renderer, side by side, as a
# user times it (docs/performance.md, "CPU light-field renderer"): 1 and 41 random valid poses
# (rotations up to 4 deg per axis, translations up to 15 mm), the two devices interleaved, three
# rounds; prints the best t1, t41 and the marginal ms per DRR = (t41 - t1) / 40 of each device.
#   tools/time-lf-devices.sh [LFDRR_BINARY] FIELD.zarr
set -euo pipefail
if [ $# -eq 1 ]; then BIN=target/release/lfdrr; FIELD=$1; else BIN=$1; FIELD=$2; fi
DIR=$(mktemp -d)
trap 'rm -rf "$DIR"' EXIT
python3 "$(dirname "$0")/random_poses.py" "$DIR/poses" 1 41
for round in 1 2 3; do
  for dev in gpu cpu; do
    for n in 1 41; do
      s=$(date +%s.%N)
      "$BIN" render --lf "$FIELD" --poses "$DIR/poses$n.txt" --device $dev --out "$DIR/$dev-$n.npy" \
        >/dev/null 2>"$DIR/$dev-$n.log" || { cat "$DIR/$dev-$n.log"; exit 1; }
      e=$(date +%s.%N)
      echo "$dev $n $(echo "$e - $s" | bc)" >> "$DIR/times.txt"
    done
  done
done
cmp -s "$DIR/gpu-41.npy" "$DIR/cpu-41.npy" && echo "41-pose outputs of gpu and cpu: identical files" \
  || echo "41-pose outputs of gpu and cpu: files differ"
python3 - "$DIR/times.txt" <<'PY'
import collections, sys
best = collections.defaultdict(lambda: 1e9)
for line in open(sys.argv[1]):
    d, n, t = line.split()
    best[(d, int(n))] = min(best[(d, int(n))], float(t))
for d in ["gpu", "cpu"]:
    t1, t41 = best[(d, 1)], best[(d, 41)]
    print(f"--device {d}: t1 {t1:.3f} s, t41 {t41:.3f} s, marginal {(t41 - t1) / 40 * 1e3:.1f} ms per DRR")
PY
