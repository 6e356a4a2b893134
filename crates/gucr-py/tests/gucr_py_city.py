"""The session fixture of the gucr Python bindings' tests: a tiny synthetic
city made by the real ``gucr`` binary (``gucr synth`` + ``gucr map build``).

Each test module imports it; it is not in a ``conftest.py`` so that it never
shadows ``tests/conftest.py`` when one pytest run collects both folders."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[3]


def gucr_binary() -> Path:
    """$GUCR_BIN, else the debug build (built here when missing or stale)."""
    if "GUCR_BIN" in os.environ:
        path = Path(os.environ["GUCR_BIN"])
        assert path.is_file(), f"GUCR_BIN={path} does not exist"
        return path
    subprocess.run(["cargo", "build", "-q", "-p", "gucr-cli"], cwd=REPO, check=True)
    return REPO / "target" / "debug" / "gucr"


def run_gucr(*args: object) -> subprocess.CompletedProcess:
    """Runs gucr and checks that it succeeds, showing its output when not."""
    proc = subprocess.run(
        [str(gucr_binary()), *map(str, args)], capture_output=True, text=True
    )
    assert proc.returncode == 0, (
        f"gucr {' '.join(map(str, args))} exited {proc.returncode}\n"
        f"stdout:\n{proc.stdout}\nstderr:\n{proc.stderr}"
    )
    return proc


@pytest.fixture(scope="session")
def city(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``gucr synth --preset tiny`` (6 database frames, 2 per query set, seed
    11) with ``city.gmap`` (points) and ``cuboids.gmap`` built from it."""
    root = tmp_path_factory.mktemp("city")
    run_gucr(
        "synth", "--preset", "tiny", "--seed", 11, "--database-frames", 6,
        "--query-frames", 2, "--out", root, "--quiet",
    )
    run_gucr("map", "build", root / "database", "--out", root / "city.gmap")
    run_gucr("map", "build", root / "database", "--out", root / "cuboids.gmap", "--cuboids")
    return root
