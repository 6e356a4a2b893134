#!/usr/bin/env bash
# Builds the web viewer (gucr-view for wasm32 + WebGL2) into target/web/:
# index.html, gucr_view.js and gucr_view_bg.wasm. Installs what is missing:
# the rustup target wasm32-unknown-unknown and wasm-bindgen-cli 0.2.130 (the
# version of the wasm-bindgen crate in Cargo.lock; they must match).
#
# Usage: scripts/build-web.sh            (release, as shipped)
#        WEB_PROFILE=web-test scripts/build-web.sh   (what `make test` checks:
#        about half the build time, a slower app)
# Serve it with `gucr view --serve --map M --results O`; `make test-web`
# builds it and checks it renders in headless Chromium.
set -euo pipefail
cd "$(dirname "$0")/.."

WASM_BINDGEN_VERSION=0.2.130
PROFILE=${WEB_PROFILE:-release}

if ! rustup target list --installed | grep -qx wasm32-unknown-unknown; then
  echo "[build-web] rustup target add wasm32-unknown-unknown"
  rustup target add wasm32-unknown-unknown
fi
if ! wasm-bindgen --version 2>/dev/null | grep -q " ${WASM_BINDGEN_VERSION}\$"; then
  # A debug build: it installs in half the time of a release one (159 s
  # against 300 s here) and still turns the viewer's wasm into the page's
  # module in seconds (11 s against 2 s).
  echo "[build-web] cargo install --debug wasm-bindgen-cli --version ${WASM_BINDGEN_VERSION} (a few minutes, once)"
  cargo install --debug wasm-bindgen-cli --version "${WASM_BINDGEN_VERSION}"
fi

TARGET_DIR=${CARGO_TARGET_DIR:-target}
case "$PROFILE" in
  dev) PROFILE_DIR=debug ;;
  *) PROFILE_DIR=$PROFILE ;;
esac

echo "[build-web] cargo rustc -p gucr-view --lib --target wasm32-unknown-unknown --profile ${PROFILE}"
# The cdylib is asked for here only, so that native builds link no extra .so.
cargo rustc -p gucr-view --lib --target wasm32-unknown-unknown --profile "$PROFILE" \
  --crate-type cdylib

OUT="$TARGET_DIR/web"
mkdir -p "$OUT"
wasm-bindgen --target web --no-typescript --out-dir "$OUT" \
  "$TARGET_DIR/wasm32-unknown-unknown/$PROFILE_DIR/gucr_view.wasm"
cp crates/gucr-view/web/index.html "$OUT/index.html"
echo "[build-web] wrote $OUT: $(du -sh "$OUT/gucr_view_bg.wasm" | cut -f1) of wasm"
