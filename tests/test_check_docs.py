"""scripts/check-docs.py (run by `make check-docs` in `make test`): it passes
on the repository's Markdown and names each wrong path, link and subcommand."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "scripts" / "check-docs.py"


def check(gucr: Path, *files: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, str(SCRIPT), "--gucr", str(gucr), *map(str, files)],
        capture_output=True, text=True,
    )


def test_the_repository_docs_pass(gucr: Path) -> None:
    proc = check(gucr)
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_wrong_paths_links_and_subcommands_are_named(gucr: Path, tmp_path: Path) -> None:
    good = tmp_path / "good.md"
    good.write_text(
        "See [the docs](" + str(ROOT / "docs" / "gmap.md") + "), `crates/gucr-core/src/lib.rs:12`,\n"
        "`gucr map add-network`, `update gucr or rebuild the map`, `out/demo/metrics.json`,\n"
        "`crates/gucr-py/tests/test_*.py`, and\n```sh\ntarget/release/gucr localise --map M q/\n```\n"
    )
    proc = check(gucr, good)
    assert proc.returncode == 0, proc.stdout
    bad = tmp_path / "bad.md"
    bad.write_text(
        "[gone](nope.md) `docs/nope.md`\n```sh\ngucr frobnicate x\ngucr map frob\n```\n"
    )
    proc = check(gucr, bad)
    assert proc.returncode == 1
    out = proc.stdout
    assert "bad.md:1: the link nope.md" in out
    assert "bad.md:1: the path docs/nope.md" in out
    assert "bad.md:3: `gucr frobnicate`" in out
    assert "bad.md:4: `gucr map frob`" in out
