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

# Proc macros are compiled for the build, not run by the tests: Cargo.toml
# names each at opt-level 0 under [profile.dev.package] (the "*" entry would
# build them at opt-level 3, the slowest part of a clean build).
meta=$(cargo metadata --format-version 1 --offline 2>/dev/null || cargo metadata --format-version 1)
missing=$(printf '%s' "$meta" | python3 -c '
import json, re, sys
meta = json.load(sys.stdin)
used = {n["id"] for n in meta["resolve"]["nodes"]}
macros = sorted({p["name"] for p in meta["packages"] if p["id"] in used and p["source"]
                 and any("proc-macro" in t["kind"] for t in p["targets"])})
toml = open("Cargo.toml").read()
named = set(re.findall(r"^([A-Za-z0-9_-]+) = \{ opt-level = 0 \}", toml, re.M))
print(" ".join(m for m in macros if m not in named))
')
if [ -n "$missing" ]; then
  echo "error: proc macros built at opt-level 3: add to Cargo.toml's [profile.dev.package]:" >&2
  for m in $missing; do echo "  $m = { opt-level = 0 }" >&2; done
  exit 1
fi
echo "check-deps: every proc macro is built at opt-level 0"
