"""Shared fixtures of the cross-crate end-to-end tests: the real `gucr` binary."""

import os
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def pytest_configure(config):
    config.addinivalue_line("markers", "sfm: runs COLMAP on synthetic panoramas (minutes; make test-sfm)")


@pytest.fixture(scope="session")
def gucr() -> Path:
    """The gucr binary: $GUCR_BIN, else a debug build made here (cargo reuses `make test`'s)."""
    if "GUCR_BIN" in os.environ:
        path = Path(os.environ["GUCR_BIN"])
        assert path.is_file(), f"GUCR_BIN={path} does not exist"
        return path
    subprocess.run(["cargo", "build", "-q", "-p", "gucr-cli"], cwd=ROOT, check=True)
    return ROOT / "target" / "debug" / "gucr"


def run(gucr: Path, *args: str, expect: int = 0) -> subprocess.CompletedProcess:
    """Runs gucr and checks its exit status, showing its output when it differs."""
    proc = subprocess.run([str(gucr), *map(str, args)], capture_output=True, text=True)
    assert proc.returncode == expect, (
        f"gucr {' '.join(map(str, args))} exited {proc.returncode}, expected {expect}\n"
        f"stdout:\n{proc.stdout}\nstderr:\n{proc.stderr}"
    )
    return proc
