#!/bin/bash
# The prepared bench for a machine with a real GPU (issue 12 item 6): builds lfdrr, prints the
# adapter, bakes a 2PP light field of the CT (128 MiB of f16 samples unless BUDGET says otherwise)
# and writes `lfdrr bench`'s speed-against-error table for whatever adapter wgpu finds (exact,
# ray-march h = 1 and 0.5, the field on the GPU renderer and on the CPU renderer, one pose per
# submission and all poses batched), then times whole processes as a user would (1 and 41 poses).
# Sized for under 8 minutes on a 16-core machine with an H100-class GPU (cold build ~3 min).
#   tools/gpu-bench.sh [CT] [OUT.md]        (defaults: ../shared/data/chest_ct.nii.gz, docs/bench-gpu.md)
#   BUDGET=4MiB POSES=3 tools/gpu-bench.sh ...   (a quick check of the script on a software adapter)
set -euo pipefail
CT=${1:-../shared/data/chest_ct.nii.gz}
OUT=${2:-docs/bench-gpu.md}
BUDGET=${BUDGET:-128MiB}
POSES=${POSES:-10}
cd "$(dirname "$0")/.."
[ -e "$CT" ] || { echo "gpu-bench: no CT at $CT (give its path as the first argument)" >&2; exit 1; }
t0=$(date +%s)
cargo build --release --quiet
BIN=target/release/lfdrr
"$BIN" info | tee "$OUT.info.txt"
nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv,noheader 2>/dev/null \
  | sed 's/^/nvidia-smi: /' | tee -a "$OUT.info.txt" || true
"$BIN" bench --ct "$CT" --lf-budgets "$BUDGET" --dpp-budgets "" --steps 1,0.5 \
  --random-poses "$POSES" --protocol false --lf-devices gpu,cpu --lf-dir target/gpu-bench-fields \
  --out "$OUT" --csv "${OUT%.md}.csv"
# Whole processes: the field the bench baked, 1 and 41 poses, each renderer, best of 2.
FIELD=$(ls -d target/gpu-bench-fields/*2pp*"${BUDGET}"*f16*.zarr 2>/dev/null | head -1 || true)
if [ -n "$FIELD" ]; then
  DIR=$(mktemp -d)
  trap 'rm -rf "$DIR"' EXIT
  python3 -c '
import random, sys
random.seed(12)
ps = [",".join(f"{v:.3f}" for v in [random.uniform(-4, 4) for _ in range(3)] + [random.uniform(-15, 15) for _ in range(3)]) for _ in range(41)]
open(sys.argv[1] + "/p41.txt", "w").write("\n".join(ps) + "\n"); open(sys.argv[1] + "/p1.txt", "w").write(ps[0] + "\n")' "$DIR"
  {
    echo
    echo "## Whole processes (\`lfdrr render --lf $FIELD --poses\`, best of 2)"
    echo
    echo "| renderer | t1 (s) | t41 (s) | marginal ms / DRR |"
    echo "|---|---:|---:|---:|"
    for dev in gpu cpu; do
      best1=1e9; best41=1e9
      for r in 1 2; do
        for n in 1 41; do
          s=$(date +%s.%N)
          "$BIN" render --lf "$FIELD" --poses "$DIR/p$n.txt" --device $dev --out "$DIR/o.npy" 2>/dev/null
          t=$(echo "$(date +%s.%N) - $s" | bc)
          if [ "$n" = 1 ]; then best1=$(echo "if ($t < $best1) $t else $best1" | bc); else best41=$(echo "if ($t < $best41) $t else $best41" | bc); fi
        done
      done
      echo "| $dev | $best1 | $best41 | $(echo "scale=2; ($best41 - $best1) * 1000 / 40" | bc) |"
    done
  } | tee -a "$OUT"
fi
echo "gpu-bench: wrote $OUT in $(( $(date +%s) - t0 )) s" | tee -a "$OUT.info.txt"
