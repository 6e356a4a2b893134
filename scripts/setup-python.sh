#!/usr/bin/env bash
# Creates (or brings up to date) the Python environment `.venv` at the repo root.
#
#   scripts/setup-python.sh [SET...]     default sets: dev bench train
#
# Each SET is `requirements/SET.txt` (pinned versions). The script is
# idempotent: it records a hash of the Python version, the chosen sets and the
# content of their requirement files in `.venv/.gucr-requirements.sha256` and
# skips the install when nothing changed. It relies on nothing installed by
# hand: a `python3` (3.10 or newer; the project machines have 3.11) and
# access to PyPI are all it needs.
#
# Environment:
#   GUCR_PYTHON   interpreter used to create the venv (default: python3.11 if
#                 found, else python3)
#   GUCR_VENV     where the venv lives (default: <repo>/.venv)
#   GUCR_FORCE=1  reinstall even when the stamp matches
set -euo pipefail

repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
venv="${GUCR_VENV:-$repo/.venv}"
stamp="$venv/.gucr-requirements.sha256"

say() { printf 'setup-python: %s\n' "$*"; }
die() { printf 'setup-python: error: %s\n' "$*" >&2; exit 1; }

sets=("$@")
if [ ${#sets[@]} -eq 0 ]; then
    # train: PyTorch for the trainer (train/, ~3 GB of CUDA wheels; runs on the CPU too).
    sets=(dev bench train)
fi
req_files=()
for set in "${sets[@]}"; do
    file="$repo/requirements/$set.txt"
    [ -f "$file" ] || die "no requirement set '$set': $file does not exist (sets: $(cd "$repo/requirements" && ls -- *.txt | sed 's/\.txt$//' | tr '\n' ' '))"
    req_files+=("$file")
done

python="${GUCR_PYTHON:-}"
if [ -z "$python" ]; then
    if command -v python3.11 >/dev/null 2>&1; then python=python3.11; else python=python3; fi
fi
command -v "$python" >/dev/null 2>&1 || die "interpreter '$python' not found: install Python 3.10+ or set GUCR_PYTHON"
"$python" -c 'import sys; sys.exit(0 if sys.version_info >= (3, 10) else 1)' \
    || die "$python is $("$python" -V 2>&1); Python 3.10 or newer is needed (set GUCR_PYTHON)"

if [ ! -x "$venv/bin/python" ] || ! "$venv/bin/python" -c 'import sys' >/dev/null 2>&1; then
    [ -e "$venv" ] && say "removing broken venv at $venv"
    rm -rf "$venv"
    say "creating venv at $venv with $("$python" -V 2>&1) ($(command -v "$python"))"
    "$python" -m venv "$venv"
else
    say "venv exists at $venv ($("$venv/bin/python" -V 2>&1))"
fi

want="$( { "$venv/bin/python" -V 2>&1; printf '%s\n' "${sets[@]}"; cat "${req_files[@]}"; } | sha256sum | cut -d' ' -f1)"
if [ "${GUCR_FORCE:-0}" != 1 ] && [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$want" ]; then
    say "requirements (${sets[*]}) already installed; nothing to do (GUCR_FORCE=1 reinstalls)"
    exit 0
fi

rm -f "$stamp"
say "upgrading pip"
"$venv/bin/python" -m pip install --quiet --disable-pip-version-check --upgrade pip
for file in "${req_files[@]}"; do
    say "installing ${file#"$repo"/}"
    "$venv/bin/python" -m pip install --quiet --disable-pip-version-check -r "$file"
done
say "checking the installed packages are consistent"
"$venv/bin/python" -m pip check
printf '%s\n' "$want" >"$stamp"
say "done: activate with 'source ${venv#"$repo"/}/bin/activate' or call ${venv#"$repo"/}/bin/python"
