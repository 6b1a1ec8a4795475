#!/bin/bash
# The prepared bench for a machine with a real GPU: builds lfdrr, prints the adapter, bakes a 2PP
# light field of the CT (128 MiB of f16 samples unless BUDGET says otherwise) and writes
# `lfdrr bench`'s speed-against-error table for whatever adapter wgpu finds (exact, ray-march
# h = 1 and 0.5, the field on the GPU renderer and on the CPU renderer, one pose per submission
# and all poses batched), profiles each stage (`lfdrr profile`: OUT-profile.md), then times
# whole processes as a user would (1 and 41 poses).
# Sized for under 8 minutes on a 16-core machine with an H100-class GPU (cold build ~3 min).
#   tools/gpu-bench.sh [CT] [OUT.md]        (defaults: ../shared/data/chest_ct.nii.gz, docs/results/bench-gpu.md)
#   BUDGET=4MiB POSES=3 tools/gpu-bench.sh ...   (a quick check of the script on a software adapter)
set -euo pipefail
CT=${1:-../shared/data/chest_ct.nii.gz}
OUT=${2:-docs/results/bench-gpu.md}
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
  # Where each stage's time goes on this adapter (per-dispatch setup, submission, GPU time from
  # timestamp queries, readback), rendering the bench's field.
  "$BIN" profile --ct "$CT" --lf "$FIELD" --poses 8 --repeat 3 --bake-out target/gpu-bench-fields/profile.zarr \
    --out "${OUT%.md}-profile.md" >/dev/null
  DIR=$(mktemp -d)
  trap 'rm -rf "$DIR"' EXIT
  python3 tools/random_poses.py "$DIR/p" 1 41
  python3 - "$BIN" "$FIELD" "$DIR" <<'PY' | tee -a "$OUT"
import subprocess, sys, time
bin_, field, d = sys.argv[1:]
print(f"\n## Whole processes (`lfdrr render --lf {field} --poses`, best of 2)\n")
print("| renderer | t1 (s) | t41 (s) | marginal ms / DRR |\n|---|---:|---:|---:|")
for dev in ["gpu", "cpu"]:
    best = {1: 1e9, 41: 1e9}
    for _ in range(2):
        for n in (1, 41):
            t = time.perf_counter()
            subprocess.run([bin_, "render", "--lf", field, "--poses", f"{d}/p{n}.txt", "--device", dev,
                            "--out", f"{d}/o.npy"], check=True, capture_output=True)
            best[n] = min(best[n], time.perf_counter() - t)
    print(f"| {dev} | {best[1]:.3f} | {best[41]:.3f} | {(best[41] - best[1]) / 40 * 1e3:.2f} |")
PY
fi
echo "gpu-bench: wrote $OUT in $(( $(date +%s) - t0 )) s" | tee -a "$OUT.info.txt"
