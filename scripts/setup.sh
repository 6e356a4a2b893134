#!/usr/bin/env bash
# Installs what gucr needs on a fresh Debian/Ubuntu machine, idempotently:
# the Rust components (rustfmt, clippy), system packages, and the Python
# virtual environment (.venv, with onnxruntime, numpy, pytest and the
# benchmark peers) through scripts/setup-python.sh.
#
# Usage: scripts/setup.sh [--no-python] [--web]
#   --web   also headless Chromium and the wasm32 target, for the web
#           viewer's check (`make test-web`, part of `make test`)
set -euo pipefail
cd "$(dirname "$0")/.."

python=1 web=0
for arg in "$@"; do
  case "$arg" in
    --no-python) python=0 ;;
    --web) web=1 ;;
    *) echo "scripts/setup.sh: unknown option $arg (options: --no-python, --web)" >&2; exit 2 ;;
  esac
done

say() { printf '\033[1;34m[setup]\033[0m %s\n' "$*"; }

# --- System packages --------------------------------------------------------
# Listed once here; later parts of the product add theirs to this list.
# First, because rustup needs curl and certificates, cargo needs a C linker
# (build-essential) and the Python environment needs python3-venv.
APT_PACKAGES=(build-essential curl ca-certificates git pkg-config python3 python3-venv
              mesa-vulkan-drivers libvulkan1)
# The web viewer's check renders the page in headless Chromium (WebGL2 on
# SwiftShader, which Chromium ships).
[ "$web" = 1 ] && APT_PACKAGES+=(chromium)
missing=()
for pkg in "${APT_PACKAGES[@]}"; do
  dpkg -s "$pkg" >/dev/null 2>&1 || missing+=("$pkg")
done
if [ ${#missing[@]} -gt 0 ]; then
  if command -v apt-get >/dev/null 2>&1; then
    SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
    say "installing system packages: ${missing[*]}"
    $SUDO apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${missing[@]}"
  else
    say "warning: cannot install ${missing[*]} (no apt-get); install them by hand"
  fi
fi

# --- Rust -------------------------------------------------------------------
if ! command -v cargo >/dev/null 2>&1; then
  if [ -x "$HOME/.cargo/bin/cargo" ]; then
    export PATH="$HOME/.cargo/bin:$PATH"
  else
    say "installing the Rust toolchain with rustup (stable, minimal profile)"
    curl --proto '=https' --tlsv1.2 -sSf https://sh.rustup.rs | sh -s -- -y --profile minimal
    export PATH="$HOME/.cargo/bin:$PATH"
  fi
fi
if command -v rustup >/dev/null 2>&1; then
  for component in rustfmt clippy; do
    if ! rustup component list --installed 2>/dev/null | grep -q "^${component}"; then
      say "adding rust component ${component}"
      rustup component add "${component}"
    fi
  done
fi

if [ "$web" = 1 ] && command -v rustup >/dev/null 2>&1 \
   && ! rustup target list --installed | grep -qx wasm32-unknown-unknown; then
  say "adding rust target wasm32-unknown-unknown (the web viewer)"
  rustup target add wasm32-unknown-unknown
fi

# --- Python -----------------------------------------------------------------
if [ "$python" = 1 ]; then
  scripts/setup-python.sh
fi
say "ready"
