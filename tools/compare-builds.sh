#!/usr/bin/env bash
# Compares, byte for byte, what two builds of lfdrr write for the same jobs on the built-in
# phantom: `lfdrr demo` (its phantom, DRRs and light field), `lfdrr render` (exact, ray-march and
# light field; NPY, EXR and PNG), `lfdrr bake` (2PP and DPP stores) and `lfdrr register` (its
# result.json less the keys that hold wall times). Exits 1 when any file differs.
#
#   tools/compare-builds.sh BASE [HEAD]
#
# BASE and HEAD are git revisions (HEAD: the current commit by default); each is checked out in
# a temporary worktree and built there (`cargo build --bin lfdrr`, the test profile's settings)
# into target/compare-builds (CARGO_TARGET_DIR overrides): a target directory of its own, since a
# worktree's crates would otherwise overwrite this checkout's build with the same names (the
# first run compiles every dependency once; later runs only the lfdrr crates). Each build
# runs the jobs in its own folder under the temporary directory it prints; the folders are kept
# when something differs. The light field is rendered by the renderer `--device auto` picks, and
# also by `--device gpu`.
set -euo pipefail
[ $# -ge 1 ] || { echo "usage: $0 BASE [HEAD]" >&2; exit 2; }
root="$(git -C "$(dirname "$0")" rev-parse --show-toplevel)"
base="$(git -C "$root" rev-parse --verify "$1^{commit}")"
head="$(git -C "$root" rev-parse --verify "${2:-HEAD}^{commit}")"
work="$(mktemp -d -t lfdrr-compare-XXXXXX)"
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$root/target/compare-builds}"
echo "== comparing ${base:0:12} with ${head:0:12} in $work"

build() { # REV NAME: builds REV's lfdrr binary into $work/NAME/lfdrr
  local src="$work/src-$2"
  git -C "$root" worktree add -q --detach "$src" "$1"
  mkdir -p "$work/$2"
  (cd "$src" && cargo build -q --bin lfdrr)
  cp "$CARGO_TARGET_DIR/debug/lfdrr" "$work/$2/lfdrr"
  git -C "$root" worktree remove --force "$src"
}

jobs() { # NAME: runs every job with $work/NAME/lfdrr, then keeps what it wrote in $work/NAME/out
  # (both builds write into the same folder: paths written into the outputs are the same)
  local bin="$work/$1/lfdrr" out="$work/out"
  rm -rf "$out" && mkdir -p "$out"
  local log="$work/$1/log.txt"
  run() { "$bin" "$@" >>"$log" 2>&1 || { echo "$1 failed: see $log" >&2; tail -5 "$log" >&2; exit 1; }; }
  printf '0,0,0,0,0,0\n2,-1,3,4,-2,5\n-4,3,-2,-6,7,-3\n1,1,-5,8,0,-8\n' >"$out/poses.txt"
  run demo --out-dir "$out/demo"
  local ct="$out/demo/phantom.mha" det=(--pixels 96,80 --field 180,160)
  run render --ct "$ct" --method exact --poses "$out/poses.txt" "${det[@]}" --out "$out/exact.npy"
  run render --ct "$ct" --poses "$out/poses.txt" "${det[@]}" --out "$out/raymarch.npy"
  run render --ct "$ct" --pose 3,-2,1,5,-4,2 "${det[@]}" --out "$out/raymarch.exr"
  run render --ct "$ct" --pose 3,-2,1,5,-4,2 "${det[@]}" --quantity intensity --out "$out/intensity.png"
  run bake --ct "$ct" --budget 4MiB --out "$out/2pp.zarr"
  run bake --ct "$ct" --param dpp --budget 4MiB --out "$out/dpp.zarr"
  for p in 2pp dpp; do
    run render --lf "$out/$p.zarr" --poses "$out/poses.txt" "${det[@]}" --out "$out/lf-$p.npy"
    run render --lf "$out/$p.zarr" --device gpu --poses "$out/poses.txt" "${det[@]}" \
      --out "$out/lf-$p-gpu.npy"
  done
  run render --lf "$out/2pp.zarr" --pose 3,-2,1,5,-4,2 "${det[@]}" --quantity wepl \
    --out "$out/lf-2pp.exr"
  # An X-ray of a known pose (ray-marched) and its registration on the 2PP field.
  run render --ct "$ct" --pose 2,-1,1.5,3,-2,4 --pixels 64 --field 200 --out "$out/xray.npy"
  run register --lf "$out/2pp.zarr" --xray "$out/xray.npy" --pixels 64 --field 200 \
    --out "$out/register.json"
  mv "$out" "$work/$1/out"
}

build "$base" base
build "$head" head
jobs base
jobs head

# result.json's wall times and the bake's timing differ from run to run: compared without them.
strip_times() {
  python3 - "$1" <<'EOF'
import json, sys
def strip(v):
    if isinstance(v, dict):
        return {k: strip(x) for k, x in v.items()
                if not (k == "seconds" or k.endswith("_s") or k.endswith("_seconds"))}
    if isinstance(v, list):
        return [strip(x) for x in v]
    return v
print(json.dumps(strip(json.load(open(sys.argv[1]))), sort_keys=True))
EOF
}

same=0 differ=0
while IFS= read -r -d '' f; do
  rel="${f#"$work/base/out/"}"
  g="$work/head/out/$rel"
  if [ ! -f "$g" ]; then
    echo "only in the base build: $rel"; differ=$((differ + 1)); continue
  fi
  if [ "$rel" = register.json ]; then
    if [ "$(strip_times "$f")" = "$(strip_times "$g")" ]; then same=$((same + 1)); else
      echo "differs: $rel"; differ=$((differ + 1)); fi
  elif cmp -s "$f" "$g"; then same=$((same + 1)); else
    echo "differs: $rel"; differ=$((differ + 1))
  fi
done < <(find "$work/base/out" -type f -print0 | sort -z)
while IFS= read -r -d '' g; do
  rel="${g#"$work/head/out/"}"
  [ -f "$work/base/out/$rel" ] || { echo "only in the head build: $rel"; differ=$((differ + 1)); }
done < <(find "$work/head/out" -type f -print0)
echo "${same} files identical, ${differ} different (${base:0:12} vs ${head:0:12})"
if [ "$differ" -eq 0 ]; then rm -rf "$work"; else echo "kept: $work"; exit 1; fi
