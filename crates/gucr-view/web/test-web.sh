#!/usr/bin/env bash
# `make test-web`: builds the web viewer, makes a tiny map and results with
# gucr itself, serves them with `gucr view --serve`, loads the page in headless
# Chromium (WebGL2 through SwiftShader) and checks that the page reports the
# scene as loaded and that the screenshot shows it (check_screenshot.py).
# Needs chromium (apt-get install -y chromium) and python3.
set -euo pipefail
cd "$(dirname "$0")/../../.."
HERE=crates/gucr-view/web
TARGET_DIR=${CARGO_TARGET_DIR:-target}
WORK="$TARGET_DIR/web-test"
CHROMIUM=${CHROMIUM:-$(command -v chromium || command -v chromium-browser || true)}
if [ -z "$CHROMIUM" ]; then
  echo "error: no chromium found; apt-get install -y chromium (or set CHROMIUM=path)" >&2
  exit 1
fi
W=1280 H=800

scripts/build-web.sh
cargo build -p gucr-cli
GUCR="$TARGET_DIR/debug/gucr"

rm -rf "$WORK" && mkdir -p "$WORK"
echo "[test-web] a tiny city, its map and oracle results in $WORK"
"$GUCR" synth --preset tiny --seed 3 --out "$WORK/city" --quiet >/dev/null
"$GUCR" map build "$WORK/city/database" --out "$WORK/city.gmap" >/dev/null
"$GUCR" localise --oracle --map "$WORK/city.gmap" "$WORK/city/queries/track" --out "$WORK/results" >/dev/null

echo "[test-web] gucr view --serve"
"$GUCR" view --serve --port 0 --web-dir "$TARGET_DIR/web" --map "$WORK/city.gmap" \
  --results "$WORK/results" >"$WORK/url.txt" 2>"$WORK/serve.log" &
SERVER=$!
PROFILE_DIRS=()
cleanup() {
  kill "$SERVER" 2>/dev/null || true
  for d in "${PROFILE_DIRS[@]}"; do rm -rf "$d"; done
}
trap cleanup EXIT
for _ in $(seq 50); do [ -s "$WORK/url.txt" ] && break; sleep 0.1; done
URL=$(head -n1 "$WORK/url.txt")
case "$URL" in
  http://127.0.0.1:*) echo "[test-web] $URL" ;;
  *) echo "error: gucr view --serve printed no URL:" >&2; cat "$WORK/serve.log" >&2; exit 1 ;;
esac

chrome() {
  local profile
  profile=$(mktemp -d)
  PROFILE_DIRS+=("$profile")
  timeout 180 "$CHROMIUM" --headless --no-sandbox --disable-gpu --enable-unsafe-swiftshader --disable-quic --no-first-run \
    --disable-background-networking --disable-component-update --disable-sync \
    --user-data-dir="$profile" --window-size=$W,$H --hide-scrollbars \
    --virtual-time-budget="${VIRTUAL_TIME_MS:-30000}" "$@" 2>>"$WORK/chromium.log"
}

echo "[test-web] headless Chromium: the page's state"
chrome --dump-dom "$URL" >"$WORK/dom.html"
STATE=$(grep -o '<body data-state="[a-z]*"' "$WORK/dom.html" | sed 's/<body //' || true)
STATUS=$(grep -o '<span id="status"[^>]*>[^<]*' "$WORK/dom.html" | sed 's/.*>//' || true)
echo "[test-web] $STATE: $STATUS"
if [ "$STATE" != 'data-state="loaded"' ]; then
  echo "error: the page did not load the scene (see $WORK/dom.html, $WORK/chromium.log)" >&2
  exit 1
fi
case "$STATUS" in
  *"12 queries (12 localised)"*) ;;
  *) echo "error: the page's summary does not list the 12 localised queries" >&2; exit 1 ;;
esac

echo "[test-web] headless Chromium: screenshot"
chrome --screenshot="$WORK/shot.png" "$URL" >/dev/null
python3 "$HERE/check_screenshot.py" "$WORK/shot.png" $W $H
echo "[test-web] passed: $WORK/shot.png"
