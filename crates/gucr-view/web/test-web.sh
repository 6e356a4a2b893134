#!/usr/bin/env bash
# `make test-web`: builds the web viewer, makes a tiny map and results with
# gucr itself, serves them with `gucr view --serve --gt Q --database D`, loads
# the page in headless Chromium (WebGL2 through SwiftShader) and checks that
# the page reports the scene as loaded with its database trail, ground truth,
# the selected query's panorama and both methods (two results folders side by
# side), and that the top-view screenshot shows the scene with the yellow
# trail, green ground truth and the first method's red and the third's blue
# cameras (check_screenshot.py).
# Needs chromium (apt-get install -y chromium) and python3.
set -euo pipefail
cd "$(dirname "$0")/../../.."
HERE=crates/gucr-view/web
TARGET_DIR=${CARGO_TARGET_DIR:-target}
# Not target/web-test: that is the web-test profile's build folder.
WORK="$TARGET_DIR/web-check"
CHROMIUM=${CHROMIUM:-$(command -v chromium || command -v chromium-browser || true)}
if [ -z "$CHROMIUM" ]; then
  echo "error: no chromium found; apt-get install -y chromium (or set CHROMIUM=path)" >&2
  exit 1
fi
W=1280 H=800

scripts/build-web.sh
# `make test` hands over the binary its cargo tests built (GUCR_BIN), as it
# does to pytest; alone, this builds it.
if [ -n "${GUCR_BIN:-}" ]; then
  GUCR=$GUCR_BIN
else
  cargo build -p gucr-cli
  GUCR="$TARGET_DIR/debug/gucr"
fi

rm -rf "$WORK" && mkdir -p "$WORK"
echo "[test-web] a tiny city, its map and oracle results in $WORK"
"$GUCR" synth --preset tiny --seed 3 --out "$WORK/city" --quiet >/dev/null
"$GUCR" map build "$WORK/city/database" --out "$WORK/city.gmap" >/dev/null
# A noisy oracle (3 m RMS on the scene coordinates, 30 % wrong instance
# labels; seeded) gives estimates metres off the truth and some failures, as
# a weak network would: red estimates, green ground truth beside them, white
# lines between, and green alone for the failed queries. Exit 2: some failed.
# 3 m at the 5-30 m the buildings are seen from is 6-34 degrees: the inlier
# threshold is 8 degrees (at the map's 0.22 no query is localised).
rc=0
"$GUCR" localise --oracle --noise-m 3 --label-error 0.3 --threshold-deg 8 --seed 1 --map "$WORK/city.gmap" \
  "$WORK/city/queries/track" --out "$WORK/results" --quiet >/dev/null 2>"$WORK/localise.log" || rc=$?
if [ "$rc" -ne 0 ] && [ "$rc" -ne 2 ]; then
  echo "error: gucr localise failed (exit $rc)" >&2
  exit 1
fi
QUERIES=$(grep -c . "$WORK/results/poses.jsonl")
LOCALISED=$(grep -c '"status":"ok"' "$WORK/results/poses.jsonl" || true)
# Two more methods to compare (the paper's figure: red, black, blue): the
# same noisy oracle with other seeds, whose estimates lie elsewhere.
for seed in 5 9; do
  rc=0
  "$GUCR" localise --oracle --noise-m 3 --label-error 0.3 --threshold-deg 8 --seed $seed --map "$WORK/city.gmap" \
    "$WORK/city/queries/track" --out "$WORK/results-$seed" --quiet >/dev/null 2>>"$WORK/localise.log" || rc=$?
  if [ "$rc" -ne 0 ] && [ "$rc" -ne 2 ]; then
    echo "error: gucr localise failed (exit $rc)" >&2
    exit 1
  fi
done

echo "[test-web] gucr view --serve"
"$GUCR" view --serve --port 0 --web-dir "$TARGET_DIR/web" --map "$WORK/city.gmap" \
  --results "$WORK/results" --label "seed 1" --results "$WORK/results-5" --label "seed 5" \
  --results "$WORK/results-9" --label "seed 9" \
  --gt "$WORK/city/queries/track" --database "$WORK/city/database" \
  >"$WORK/url.txt" 2>"$WORK/serve.log" &
SERVER=$!
PROFILE_DIRS=()
cleanup() {
  kill "$SERVER" 2>/dev/null || true
  for d in "${PROFILE_DIRS[@]}"; do rm -rf "$d"; done
}
trap cleanup EXIT
for _ in $(seq 50); do [ -s "$WORK/url.txt" ] && break; sleep 0.1; done
URL=$(head -n1 "$WORK/url.txt")
# Select the first query (its panorama shows) and look from the top.
PAGE="$URL&select=0&view=top"
case "$URL" in
  http://127.0.0.1:*) echo "[test-web] $URL" ;;
  *) echo "error: gucr view --serve printed no URL:" >&2; cat "$WORK/serve.log" >&2; exit 1 ;;
esac

# Chromium's virtual time runs on while the server answers, so a panorama
# it scales on the first request (then keeps) can come after the budget:
# ask for every panorama of scene.json once first, as a browser would
# eventually have it.
python3 - "$URL" <<'PY'
import json, sys, urllib.parse, urllib.request
base = sys.argv[1].split("?", 1)[0]
scene = json.load(urllib.request.urlopen(urllib.parse.urljoin(base, "data/scene.json"), timeout=60))
for ref in scene.get("panoramas", []):
    urllib.request.urlopen(urllib.parse.urljoin(base, ref["url"]), timeout=60).read()
print(f"[test-web] the server scaled {len(scene.get('panoramas', []))} panoramas")
PY

chrome() {
  local profile
  profile=$(mktemp -d)
  PROFILE_DIRS+=("$profile")
  timeout 300 "$CHROMIUM" --headless --no-sandbox --disable-gpu --enable-unsafe-swiftshader --disable-quic --no-first-run \
    --disable-background-networking --disable-component-update --disable-sync \
    --user-data-dir="$profile" --window-size=$W,$H --hide-scrollbars \
    --virtual-time-budget="${VIRTUAL_TIME_MS:-30000}" "$@" 2>>"$WORK/chromium.log"
}

echo "[test-web] headless Chromium: the page's state"
# Chromium's virtual time can run out before a cold start (wasm compile under
# load, the panorama's fetch and decode) has finished: with the quick
# profile's slower app about one load in three, so try up to five times.
for attempt in 1 2 3 4 5; do
  started=$SECONDS
  chrome --dump-dom "$PAGE" >"$WORK/dom.html" || echo "[test-web] chromium exit $?"
  echo "[test-web] attempt $attempt took $((SECONDS - started)) s"
  STATE=$(grep -o '<body data-state="[a-z]*"' "$WORK/dom.html" | sed 's/<body //' || true)
  PANORAMA=$(grep -o '<body [^>]*data-panorama="[a-z]*"' "$WORK/dom.html" | grep -o 'data-panorama="[a-z]*"' || true)
  [ "$STATE" = 'data-state="loaded"' ] && [ "$PANORAMA" = 'data-panorama="shown"' ] && break
  echo "[test-web] attempt $attempt: $STATE $PANORAMA"
done
STATUS=$(grep -o '<span id="status"[^>]*>[^<]*' "$WORK/dom.html" | sed 's/.*>//' || true)
echo "[test-web] $STATE: $STATUS"
if [ "$STATE" != 'data-state="loaded"' ]; then
  echo "error: the page did not load the scene (see $WORK/dom.html, $WORK/chromium.log)" >&2
  exit 1
fi
case "$STATUS" in
  *"$QUERIES queries ($QUERIES with ground truth)"*) ;;
  *) echo "error: the page's summary does not list the $QUERIES queries with ground truth" >&2; exit 1 ;;
esac
case "$STATUS" in
  *"seed 1: $LOCALISED of $QUERIES localised; seed 5: "*"; seed 9: "*) ;;
  *) echo "error: the page's summary does not list the three methods ($LOCALISED of $QUERIES localised by the first)" >&2; exit 1 ;;
esac
case "$STATUS" in
  *" 0 database cameras"*|*"no database"*) echo "error: the page shows no database trail" >&2; exit 1 ;;
  *" database cameras"*) ;;
  *) echo "error: the page's summary does not count the database cameras" >&2; exit 1 ;;
esac
echo "[test-web] $PANORAMA"
if [ "$PANORAMA" != 'data-panorama="shown"' ]; then
  echo "error: the selected query's panorama (/data/query/...) is not shown" >&2
  exit 1
fi

echo "[test-web] headless Chromium: screenshot"
chrome --screenshot="$WORK/shot.png" "$PAGE" >/dev/null
# The 3D view is above the details panel of the selected query (< 300 px).
python3 "$HERE/check_screenshot.py" "$WORK/shot.png" $W $H --bottom-panel 300 \
  --min-yellow 500 --min-green 100 --min-red 20 --min-blue 20
echo "[test-web] passed: $WORK/shot.png"
