#!/usr/bin/env bash
# L5 against L2 and PoseNet at equal training time: the three run side by side
# (one torch thread each, so they share the CPU equally) with the same time
# budget and the CPU configuration, then each is evaluated on a query set.
#
#   train/compare.sh DATABASE MAP QUERIES OUT [SECONDS]      (default 600 s)
#
# Prints one JSON line per loss (gucr_train.evaluate) and writes OUT/<loss>/.
set -euo pipefail
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
py="${PY:-$repo/.venv/bin/python}"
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
done
