"""gucr.Results: a results folder of ``gucr localise --out`` read by the
core's reader, as numpy arrays (one row per query, in batch order)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import gucr
from gucr_py_city import city, run_gucr  # noqa: F401  (the session fixture)

REPO = Path(__file__).resolve().parents[3]
FIXTURE = REPO / "crates" / "gucr-core" / "tests" / "fixtures" / "results-v0.1.0"


def test_results_of_gucr_0_1_0_read_as_arrays() -> None:
    r = gucr.Results(FIXTURE)
    lines = [json.loads(l) for l in (FIXTURE / "poses.jsonl").read_text().splitlines()]
    n = len(lines)
    assert len(r) == n and r.names == [l["name"] for l in lines]
    assert r.ok.dtype == np.bool_ and r.ok.tolist() == [l["status"] == "ok" for l in lines]
    assert r.camera_from_world.shape == (n, 4, 4)
    assert r.camera_centre.shape == (n, 3)
    for k, l in enumerate(lines):
        if l["status"] == "ok":
            np.testing.assert_allclose(r.camera_centre[k], l["camera_centre"], rtol=0, atol=0)
            assert r.position_error_m[k] == l["position_error_m"]
            assert r.rotation_error_deg[k] == l["rotation_error_deg"]
            assert r.num_inliers[k] == l["num_inliers"]
            # The matrix maps the estimated centre to the camera origin.
            c = np.append(r.camera_centre[k], 1.0)
            np.testing.assert_allclose((r.camera_from_world[k] @ c)[:3], 0.0, atol=1e-9)
        else:
            assert np.isnan(r.camera_from_world[k]).all() and np.isnan(r.position_error_m[k])
            assert r.reasons[k] == l["reason"]
    assert r.manifest is not None and r.manifest["query_names"] == r.names
    assert r.metrics is not None and r.metrics["n_failed"] == int((~r.ok).sum())
    assert r.records()[0]["name"] == lines[0]["name"]


def test_results_of_a_fresh_batch_and_a_torn_file(city: Path, tmp_path: Path) -> None:  # noqa: F811
    out = tmp_path / "oracle"
    run_gucr(
        "localise", "--oracle", "--map", city / "city.gmap", city / "queries" / "track",
        "--out", out, "--quiet", "--no-points",
    )
    r = gucr.Results(out)
    assert len(r) == 2 and r.ok.all()
    assert (r.position_error_m < 0.05).all()
    torn = out / "poses.jsonl"
    torn.write_text(torn.read_text() + '{"index": 2, "na')
    with pytest.raises(gucr.GucrError, match="line 3"):
        gucr.Results(out)
    with pytest.raises(gucr.GucrError, match="gucr localise"):
        gucr.Results(tmp_path / "nothing")
