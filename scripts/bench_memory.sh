#!/usr/bin/env bash
# Peak memory of `sharphdr merge` (classic, no deblurring) on large brackets (issue 5, item 3).
#
#   scripts/bench_memory.sh [--max-memory 4GiB] [--cases "7x6000x4000 5x3000x2000"]
#
# Generates synthetic EXIF-less JPEG brackets under target/membench/<n>x<w>x<h>/ (once; from
# ../shared/data/hdr_gt/StillLife.exr scaled up, each frame shifted and rotated, exposures one
# stop apart, a gamma-2.2 camera, quality 92), builds the release binary, runs
# `sharphdr merge FRAMES --times ... -o out.exr --max-memory BUDGET` under /usr/bin/time and
# prints per case the peak RSS, the decoded frames' size in f32 (n * w * h * 3 * 4 bytes), their
# ratio, the budget, and the wall time.
set -euo pipefail
ROOT="$(cd "$(dirname "$0")/.." && pwd)"
BUDGET="4GiB"
CASES="7x6000x4000 5x3000x2000"
while [ $# -gt 0 ]; do
  case "$1" in
    --max-memory) BUDGET="$2"; shift 2 ;;
    --cases) CASES="$2"; shift 2 ;;
    *) echo "unknown argument $1" >&2; exit 2 ;;
  esac
done
BIN="${SHARPHDR_BIN:-$ROOT/target/release/sharphdr}"
if [ -z "${SHARPHDR_BIN:-}" ]; then
  (cd "$ROOT" && cargo build --release -q -p sharphdr-cli)
fi
[ -x /usr/bin/time ] || { echo "needs /usr/bin/time (apt-get install time)" >&2; exit 1; }
GT="$(cd "$ROOT/../shared/data/hdr_gt" && pwd)/StillLife.exr"
printf '%-14s %10s %12s %7s %10s %8s\n' case peak_MiB decoded_MiB ratio budget wall_s
for c in $CASES; do
  IFS=x read -r N W H <<<"$c"
  DIR="$ROOT/target/membench/$c"
  if [ ! -f "$DIR/times.txt" ]; then
    mkdir -p "$DIR"
    python3 - "$GT" "$DIR" "$N" "$W" "$H" <<'PY'
import sys, os, math
os.environ.setdefault("OPENCV_IO_ENABLE_OPENEXR", "1")
import numpy as np, cv2
gt, out, n, w, h = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4]), int(sys.argv[5])
sys.path.insert(0, os.path.join(os.path.dirname(gt), "..", "..", "eval"))
import hdrio  # ../shared/eval's reader (RGB); cv2 writes BGR
img = np.ascontiguousarray(hdrio.read_hdr(gt)[:, :, ::-1])
img = cv2.resize(img, (w, h), interpolation=cv2.INTER_CUBIC)
img = np.maximum(img, 0) / max(float(np.percentile(img, 99)), 1e-6)
rng = np.random.default_rng(5)
times = []
ref = n // 2
for i in range(n):
    t = 2.0 ** (i - ref) / 8.0
    times.append(t)
    if i == ref:
        moved = img
    else:
        dx, dy = rng.uniform(-12, 12, 2)
        th = rng.uniform(-0.6, 0.6)
        m = cv2.getRotationMatrix2D(((w - 1) / 2, (h - 1) / 2), th, 1.0)
        m[:, 2] += (dx, dy)
        moved = cv2.warpAffine(img, m, (w, h), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                               borderMode=cv2.BORDER_REFLECT)
    z = np.clip(moved * (8.0 * t), 0, 1) ** (1 / 2.2)
    z = (z * 255 + 0.5).astype(np.uint8)
    cv2.imwrite(os.path.join(out, f"frame{i}.jpg"), z, [cv2.IMWRITE_JPEG_QUALITY, 92])
    del moved, z
open(os.path.join(out, "times.txt"), "w").write(",".join(f"{t:g}" for t in times) + "\n")
PY
  fi
  FRAMES=$(for i in $(seq 0 $((N - 1))); do printf '%s ' "$DIR/frame$i.jpg"; done)
  TIMES=$(cat "$DIR/times.txt")
  LOG="$DIR/time.log"
  /usr/bin/time -v "$BIN" merge $FRAMES --times "$TIMES" -o "$DIR/out.exr" \
    --no-deblur --max-memory "$BUDGET" --quiet 2>"$LOG" || { cat "$LOG" >&2; exit 1; }
  PEAK_KB=$(awk -F: '/Maximum resident set size/ {gsub(/ /, "", $2); print $2}' "$LOG")
  WALL=$(awk '/Elapsed \(wall clock\)/ {print $NF}' "$LOG")
  python3 - "$c" "$PEAK_KB" "$N" "$W" "$H" "$BUDGET" "$WALL" <<'PY'
import sys
c, kb, n, w, h, budget, wall = sys.argv[1], int(sys.argv[2]), *map(int, sys.argv[3:6]), sys.argv[6], sys.argv[7]
dec = n * w * h * 3 * 4
peak = kb * 1024
print(f"{c:<14} {peak / 2**20:10.0f} {dec / 2**20:12.0f} {peak / dec:7.2f} {budget:>10} {wall:>8}")
PY
done
