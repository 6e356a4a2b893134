#!/usr/bin/env bash
# Keeps the layering honest (as rerun does): gucr-core is the engine and must
# never pull in a UI, Python or argument-parsing crate, directly or not.
set -euo pipefail
cd "$(dirname "$0")/.."
forbidden='^(egui|eframe|egui-wgpu|egui_kittest|wgpu|winit|pyo3|numpy|clap|indicatif|plotters) '
deps=$(cargo tree -p gucr-core -e normal,build --prefix none --no-dedupe --offline 2>/dev/null \
  || cargo tree -p gucr-core -e normal,build --prefix none --no-dedupe)
if bad=$(printf '%s\n' "$deps" | grep -E "$forbidden" | sort -u) && [ -n "$bad" ]; then
  echo "error: gucr-core depends on crates that belong to other layers:" >&2
  printf '  %s\n' "$bad" >&2
  echo "Move that code to gucr-cli, gucr-view or gucr-py." >&2
  exit 1
fi
echo "check-deps: gucr-core is free of UI, Python and CLI crates ($(printf '%s\n' "$deps" | sort -u | wc -l) crates checked)"

# `gucr plot` draws its PNGs with an embedded font: plotters must not bring
# in font-kit or fontconfig (system fonts a CI machine may lack).
cli=$(cargo tree -p gucr-cli -e normal,build --prefix none --no-dedupe --offline 2>/dev/null \
  || cargo tree -p gucr-cli -e normal,build --prefix none --no-dedupe)
if bad=$(printf '%s\n' "$cli" | grep -E '^(font-kit|yeslogic-fontconfig-sys|servo-fontconfig|freetype-sys) ' | sort -u) && [ -n "$bad" ]; then
  echo "error: gucr-cli depends on system-font crates (plotters' ttf feature?):" >&2
  printf '  %s\n' "$bad" >&2
  echo "Keep plotters at default-features = false with ab_glyph (Cargo.toml)." >&2
  exit 1
fi
echo "check-deps: gucr-cli draws plots without system fonts"
