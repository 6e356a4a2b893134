"""Fixtures of the trainer tests: a tiny synthetic city made by the real gucr binary."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import sys

import pytest
import torch

ROOT = Path(__file__).resolve().parents[2]
# The package is importable without `pip install ./train`.
sys.path.insert(0, str(ROOT / "train"))

# One thread: fastest on the shared 2-core machines, and deterministic.
torch.set_num_threads(1)


@pytest.fixture(scope="session")
def gucr() -> Path:
    """The gucr binary: $GUCR_BIN, else a debug build made here."""
    if "GUCR_BIN" in os.environ:
        path = Path(os.environ["GUCR_BIN"])
        assert path.is_file(), f"GUCR_BIN={path} does not exist"
        return path.resolve()
    subprocess.run(["cargo", "build", "-q", "-p", "gucr-cli"], cwd=ROOT, check=True)
    return ROOT / "target" / "debug" / "gucr"


@pytest.fixture(scope="session")
def tiny_city(gucr: Path, tmp_path_factory) -> Path:
    """``gucr synth --preset tiny`` (40 database frames, 128x64) and its map ``city.gmap``."""
    root = tmp_path_factory.mktemp("city")
    subprocess.run([str(gucr), "synth", "--preset", "tiny", "--seed", "3", "--out", str(root), "--quiet"], check=True, capture_output=True)
    subprocess.run([str(gucr), "map", "build", str(root / "database"), "--out", str(root / "city.gmap")], check=True, capture_output=True)
    return root


@pytest.fixture(scope="session")
def tiny_cache(tiny_city: Path, tmp_path_factory) -> Path:
    """The training cache of the tiny city at input 64x32, stride 4 (output 16x8)."""
    from gucr_train.data import build_cache

    out = tmp_path_factory.mktemp("cache") / "cache.npz"
    return build_cache(tiny_city / "database", tiny_city / "city.gmap", out, 64, 32, 4, progress=False)
