"""Smoke test of bench/pipeline_peers.py on tiny data (not timed): the data
set-up, both pipelines and the result rows.

Run with `.venv/bin/python -m pytest bench`.
"""

from __future__ import annotations

import math
import os
import subprocess
from pathlib import Path

import numpy as np

import pipeline_peers as bp

ROOT = Path(__file__).resolve().parents[1]


def gucr_binary() -> Path:
    if "GUCR_BIN" in os.environ:
        return Path(os.environ["GUCR_BIN"])
    subprocess.run(["cargo", "build", "-q", "-p", "gucr-cli"], cwd=ROOT, check=True)
    return ROOT / "target" / "debug" / "gucr"


def test_bearings_follow_gucrs_convention() -> None:
    b = bp.equirect_bearings(4, 2)
    assert np.allclose(np.linalg.norm(b, axis=1), 1.0)
    # Column centres at longitudes -135, -45, 45, 135 degrees; upper row looks up (y < 0).
    assert np.all(b[:4, 1] < 0) and np.all(b[4:, 1] > 0)
    assert np.allclose(np.degrees(np.arctan2(b[:4, 0], b[:4, 2])), [-135, -45, 45, 135])


def test_quick_run_localises_with_both_pipelines(tmp_path: Path) -> None:
    result = bp.main(["--quick", "--gucr", str(gucr_binary()), "--work", str(tmp_path / "work"),
                      "--results", str(tmp_path / "results")])
    rows = {r["pipeline"].split()[0]: r for r in result["rows"]}
    assert set(rows) == {"python", "gucr"}
    for r in rows.values():
        assert r["queries"] == 6 and r["failed"] == 0
        assert r["queries_per_s"] > 0
        # 128x64 queries give a 32x16 output grid: decimetres to a metre, a few degrees.
        assert math.isfinite(r["median_position_error_m"]) and r["median_position_error_m"] < 2.0, r
        assert r["median_rotation_error_deg"] < 10.0, r
    assert "inference" in rows["gucr"]["median_stage_ms"]
    assert not (tmp_path / "results").exists()  # --quick saves nothing
