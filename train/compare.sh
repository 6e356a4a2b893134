#!/usr/bin/env bash
# L5 against L2 and PoseNet at equal training time: the three run side by side
# (one torch thread each, so they share the CPU equally) with the same time
# budget and the CPU configuration, then each is evaluated on a query set.
#
#   train/compare.sh DATABASE MAP QUERIES OUT [SECONDS]      (default 600 s)
#
# Prints per loss one JSON line of gucr_train.evaluate (Python, pixel accuracy
# and PoseNet's pose errors) and one of `gucr localise` on its exported map
# (every loss exports: docs/network.md, output layouts), and writes
# OUT/<loss>/ (checkpoint, net.gmap, loc/ with poses.jsonl and metrics.json).
# GUCR names the gucr binary (default target/release/gucr, else target/debug/gucr).
set -euo pipefail
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
py="${PY:-$repo/.venv/bin/python}"
gucr="${GUCR:-$repo/target/release/gucr}"
[ -x "$gucr" ] || gucr="$repo/target/debug/gucr"
[ -x "$gucr" ] || { echo "no gucr binary: cargo build --release -p gucr-cli, or set GUCR" >&2; exit 2; }
[ $# -ge 4 ] || { echo "usage: $0 DATABASE MAP QUERIES OUT [SECONDS]" >&2; exit 2; }
db=$1 map=$2 queries=$3 out=$4 budget=${5:-600}
mkdir -p "$out"
export PYTHONPATH="$repo/train${PYTHONPATH:+:$PYTHONPATH}"
cache="$out/cache.npz"
[ -f "$cache" ] || "$py" -c "from gucr_train.data import build_cache; build_cache('$db', '$map', '$cache', 256, 128, 4, progress=False)"
pids=()
for loss in l5-lrec-lab l2-rec posenet; do
  mkdir -p "$out/$loss"
  "$py" -m gucr_train --data "$db" --map "$map" --cache "$cache" --out "$out/$loss" --loss "$loss" \
    --epochs 100 --time-budget-s "$budget" --quiet >"$out/$loss/stdout.log" 2>&1 &
  pids+=($!)
done
for pid in "${pids[@]}"; do wait "$pid"; done
for loss in l5-lrec-lab l2-rec posenet; do
  "$py" -m gucr_train.evaluate "$out/$loss/checkpoint.pt" --queries "$queries" --map "$map" \
    --cache "$out/cache-queries.npz" | "$py" -c 'import json,sys; print(json.dumps(json.load(sys.stdin)))'
  "$py" -m gucr_train.export "$out/$loss/checkpoint.pt" --map "$map" --out "$out/$loss/net.gmap" \
    --gucr "$gucr" >"$out/$loss/export.json"
  # The RANSAC threshold calibrated to each network, as --export-map does (PoseNet runs no RANSAC).
  [ "$loss" = posenet ] || "$py" -m gucr_train.calibrate "$out/$loss/net.gmap" --data "$db" >"$out/$loss/calibration.json"
  "$gucr" localise --map "$out/$loss/net.gmap" "$queries" --out "$out/$loss/loc" --gt "$queries" \
    --quiet >"$out/$loss/localise.log" || [ $? -eq 2 ]
  "$py" -c 'import json,sys
m = json.load(open(sys.argv[2] + "/metrics.json")); run = json.load(open(sys.argv[2] + "/run.json"))
keys = ("n_queries", "n_failed", "median_position_error_m", "median_rotation_error_deg", "pct_within_0_5m")
print(json.dumps({"loss": sys.argv[1], "gucr_localise": {"output_layout": run["options"]["output_layout"], **{k: m.get(k) for k in keys}}}))' \
    "$loss" "$out/$loss/loc"
done
