#!/bin/bash
# Whole-process timing of lfdrr against plastimatch's exact CPU DRR, side by side, as a user times
# it (docs/performance.md, "Against plastimatch"). Every command reads the CT from disk;
# interleaved, three rounds, best of 3:
#   plastimatch drr -i exact         1 and 11 DRRs (gantry 0..10 deg)
#   lfdrr render --method exact      1 and 11 poses
#   lfdrr render --method raymarch   1 and 11 poses, --step 1 and --step 0.5
#   lfdrr render --lf FIELD          1 and 41 poses, --device cpu and --device gpu
# 512² DRRs over the reference detector (200 mm at the isocenter, SAD 1000, SID 1600), random
# valid poses (rotations up to 4 deg per axis, translations up to 15 mm). Marginal cost per DRR =
# (t_n - t_1) / (n - 1). Writes a Markdown table (machine and adapter named) to OUT.
#   tools/time-vs-plastimatch.sh [LFDRR_BINARY] CT FIELD.zarr OUT.md
set -euo pipefail
if [ $# -eq 3 ]; then BIN=target/release/lfdrr; CT=$1; FIELD=$2; OUT=$3
else BIN=$1; CT=$2; FIELD=$3; OUT=$4; fi
command -v plastimatch >/dev/null || { echo "plastimatch is not installed (apt-get install plastimatch)" >&2; exit 1; }
DIR=$(mktemp -d)
trap 'rm -rf "$DIR"' EXIT
python3 "$(dirname "$0")/random_poses.py" "$DIR/poses" 1 11 41
# plastimatch's exact DRR misses a volume whose direction cosines are not the identity (every
# pixel 0 for the chest CT, stored y-flipped): convert it once, outside the timing, to a MetaImage
# with an identity direction (axes with a negative cosine flipped, the origin moved; the same
# voxels at the same places).
plastimatch convert --input "$CT" --output-img "$DIR/ct-lps.mha" >/dev/null
python3 - "$DIR/ct-lps.mha" "$DIR/ct.mha" <<'PY'
import sys
import numpy as np
src, dst = sys.argv[1:]
raw = open(src, "rb").read()
end = raw.index(b"ElementDataFile = LOCAL\n") + len(b"ElementDataFile = LOCAL\n")
head = dict(l.split(" = ", 1) for l in raw[:end].decode().splitlines() if " = " in l)
assert head.get("CompressedData", "False") == "False"
dims = [int(v) for v in head["DimSize"].split()]
types = {"MET_SHORT": np.int16, "MET_FLOAT": np.float32, "MET_USHORT": np.uint16,
         "MET_INT": np.int32, "MET_UCHAR": np.uint8, "MET_CHAR": np.int8}
a = np.frombuffer(raw[end:], dtype=types[head["ElementType"]]).reshape(dims[::-1])
m = np.array([float(v) for v in head["TransformMatrix"].split()]).reshape(3, 3)
sp = [float(v) for v in head["ElementSpacing"].split()]
org = [float(v) for v in head["Offset"].split()]
assert np.allclose(np.abs(m), np.eye(3)), "only axis-aligned directions"
for ax in range(3):
    if m[ax, ax] < 0:  # storage axis ax runs along -ax: flip it
        a = np.flip(a, axis=2 - ax)
        org[ax] = org[ax] - (dims[ax] - 1) * sp[ax]
out = "\n".join([
    "ObjectType = Image", "NDims = 3", "BinaryData = True", "BinaryDataByteOrderMSB = False",
    "CompressedData = False", "TransformMatrix = 1 0 0 0 1 0 0 0 1",
    "Offset = " + " ".join(f"{v:.6f}" for v in org), "ElementSpacing = " + head["ElementSpacing"],
    "DimSize = " + head["DimSize"], "ElementType = " + head["ElementType"],
    "ElementDataFile = LOCAL", ""]).encode()
open(dst, "wb").write(out + np.ascontiguousarray(a).tobytes())
PY
PMCT="$DIR/ct.mha"
# plastimatch's isocenter: the CT's centre in its own (DICOM) coordinates.
ISO=$(plastimatch header "$PMCT" | python3 -c '
import sys
h = dict(l.split(" = ", 1) for l in sys.stdin.read().splitlines() if " = " in l)
o = [float(v) for v in h["Origin"].split()]
n = [int(v) for v in h["Size"].split()]
s = [float(v) for v in h["Spacing"].split()]
d = [float(v) for v in h["Direction"].split()]
c = [o[r] + sum(d[3 * r + k] * (n[k] - 1) / 2 * s[k] for k in range(3)) for r in range(3)]
print(" ".join(f"{v:.3f}" for v in c))')

run() { # name n command...
  local name=$1 n=$2; shift 2
  local s e
  s=$(date +%s.%N)
  "$@" >"$DIR/$name-$n.log" 2>&1 || { cat "$DIR/$name-$n.log" >&2; exit 1; }
  e=$(date +%s.%N)
  echo "$name $n $(echo "$e - $s" | bc)" >> "$DIR/times.txt"
}
pm() { # n
  rm -rf "$DIR/pm"; mkdir -p "$DIR/pm"
  run plastimatch-exact "$1" plastimatch drr -i exact -a "$1" -N 1 --sad 1000 --sid 1600 \
    -r "512 512" -z "320 320" -o "$ISO" -t raw -I "$PMCT" -O "$DIR/pm/drr"
}
lf() { # name n args...
  local name=$1 n=$2; shift 2
  run "$name" "$n" "$BIN" render --poses "$DIR/poses$n.txt" --pixels 512 --out "$DIR/$name-$n.npy" "$@"
}
for round in 1 2 3; do
  echo "round $round" >&2
  for n in 1 11; do pm $n; done
  for n in 1 11; do lf exact $n --ct "$CT" --method exact; done
  for n in 1 11; do lf raymarch-h1 $n --ct "$CT" --method raymarch --step 1; done
  for n in 1 11; do lf raymarch-h0.5 $n --ct "$CT" --method raymarch --step 0.5; done
  for n in 1 41; do lf lf-cpu $n --lf "$FIELD" --device cpu; done
  for n in 1 41; do lf lf-gpu $n --lf "$FIELD" --device gpu; done
done
# A DRR that missed the volume would time nothing: every one must see the CT.
python3 - "$DIR/pm" <<'PY'
import glob, sys
import numpy as np
files = sorted(glob.glob(sys.argv[1] + "/drr*.raw"))
assert len(files) == 11, files
for f in files:
    a = np.fromfile(f, dtype=np.float32)
    assert a.size == 512 * 512 and (a > 0).mean() > 0.5, f"{f}: plastimatch's DRR is empty"
PY
ADAPTER=$("$BIN" info 2>/dev/null | sed -n 's/^adapter: //p')
TYPE=$("$BIN" info 2>/dev/null | sed -n 's/^  type: //p')
MODEL=$(sed -n 's/^model name\s*: //p' /proc/cpuinfo | head -1)
python3 - "$DIR/times.txt" "$OUT" "$CT" "$FIELD" "$MODEL, $(nproc) cores" "$ADAPTER ($TYPE)" \
  "$(plastimatch --version 2>&1 | head -1); its input: the CT converted to an identity-direction MetaImage (outside the timing)" "$(uptime | sed 's/.*load average: //')" \
  "tools/time-vs-plastimatch.sh $BIN $CT $FIELD $OUT" "$("$BIN" --version)" "$(date -u '+%Y-%m-%d %H:%M UTC')" <<'PY'
import collections, sys
times, out, ct, field, machine, adapter, pmv, load, command, build, date = sys.argv[1:]
best = collections.defaultdict(lambda: 1e9)
for line in open(times):
    k, n, t = line.split()
    best[(k, int(n))] = min(best[(k, int(n))], float(t))
rows = [
    ("plastimatch-exact", "plastimatch exact (CPU Siddon)", 11),
    ("exact", "lfdrr exact (CPU f64 Siddon)", 11),
    ("raymarch-h1", "lfdrr ray-march h = 1 (adapter)", 11),
    ("raymarch-h0.5", "lfdrr ray-march h = 0.5 (adapter)", 11),
    ("lf-cpu", "lfdrr 2PP light field, --device cpu", 41),
    ("lf-gpu", "lfdrr 2PP light field, --device gpu (adapter)", 41),
]
marg = {k: (best[(k, n)] - best[(k, 1)]) / (n - 1) for k, _, n in rows}
pm = marg["plastimatch-exact"]
L = ["# lfdrr against plastimatch, whole processes", "",
     f"Written by `{command}` on {date} ({build}). Every command a separate process reading the CT "
     "(or the field) from disk; interleaved, three rounds, best of 3; marginal cost per DRR = "
     "(t_n - t_1) / (n - 1). 512² DRRs, reference detector (200 mm at the isocenter, SAD 1000, "
     "SID 1600), random valid poses.", "",
     f"- Machine: {machine}; adapter: {adapter}; load average at the end: {load}",
     f"- CT: `{ct}`; field: `{field}`", f"- {pmv}", "",
     "| command | t_1 (s) | t_n (s) | n | marginal ms / DRR | plastimatch / this |",
     "|---|---:|---:|---:|---:|---:|"]
for k, name, n in rows:
    L.append(f"| {name} | {best[(k, 1)]:.3f} | {best[(k, n)]:.3f} | {n} | {marg[k] * 1e3:.1f} | "
             f"{pm / marg[k]:.1f}x |")
L += ["", "11 DRRs as one process each (t_11): " + ", ".join(
    f"{name} {best[(k, 11)]:.2f} s" for k, name, n in rows if n == 11) + ".",
    "", f"Light field (CPU renderer) against lfdrr's ray-march h = 0.5: "
    f"{marg['raymarch-h0.5'] / marg['lf-cpu']:.1f}x; against plastimatch exact: {pm / marg['lf-cpu']:.1f}x.", ""]
open(out, "w").write("\n".join(L))
print("\n".join(L))
PY
