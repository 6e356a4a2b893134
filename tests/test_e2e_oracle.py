"""End to end, through the real binary: synthesise a city, build its map,
localise its query sets with oracle predictions, and check the files and
figures the contract promises (the invocations of issue 3, as written)."""

import json
import math
import shutil
from pathlib import Path

import pytest

from conftest import run

METRIC_KEYS = [
    "n_queries", "n_failed", "median_position_error_m", "median_rotation_error_deg",
    "p95_position_error_m", "p95_rotation_error_deg", "pct_within_0_5m", "pct_within_1m",
    "pct_within_3m", "mean_dist_within_3m", "queries_per_s",
]


@pytest.fixture(scope="module")
def city(gucr, tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("city") / "D"
    run(gucr, "synth", "--preset", "tiny", "--seed", "7", "--out", d, "--quiet")
    for sub in ["database", "queries/track", "queries/missing", "queries/othercam"]:
        assert (d / sub / "images").is_dir(), sub
    run(gucr, "map", "build", d / "database", "--out", d / "city.gmap")
    run(gucr, "map", "build", d / "database", "--out", d / "cuboids.gmap", "--cuboids")
    return d


def test_map_info_describes_the_map(gucr, city):
    info = json.loads(run(gucr, "map", "info", city / "city.gmap", "--json").stdout)
    # The tiny preset: 7 classes and 10 buildings, every building with statistics.
    assert (info["labels"], info["classes"], info["instances"]) == (17, 7, 10)
    assert info["instances_with_stats"] == 10 and info["cuboids"] == 10
    assert info["points"] > 1000 and info["network_bytes"] is None
    assert info["camera"]["model"] == "equirectangular"
    assert info["provenance"]["map_kind"] == "point_cloud"
    cuboid_info = json.loads(run(gucr, "map", "info", city / "cuboids.gmap", "--json").stdout)
    assert cuboid_info["provenance"]["map_kind"] == "cuboids"
    out = run(gucr, "map", "info", city / "city.gmap").stdout
    assert "equirectangular 128x64" in out and "17: 7 classes, 10 instances" in out


def test_noiseless_oracle_is_exact(gucr, city, tmp_path):
    out = tmp_path / "O"
    run(gucr, "localise", "--oracle", "--map", city / "city.gmap", city / "queries" / "track",
        "--out", out, "--quiet")
    metrics = json.loads((out / "metrics.json").read_text())
    for key in METRIC_KEYS:
        assert key in metrics, key
    assert metrics["n_queries"] == 12 and metrics["n_failed"] == 0
    assert metrics["median_position_error_m"] < 1e-4
    assert metrics["median_rotation_error_deg"] < 1e-4
    assert metrics["pct_within_0_5m"] == 100.0
    lines = [json.loads(line) for line in (out / "poses.jsonl").read_text().splitlines()]
    assert len(lines) == 12
    for line in lines:
        assert line["status"] == "ok"
        centre = line["camera_centre"]
        assert centre == pytest.approx(line["world_from_camera"]["translation"])
        q = line["camera_from_world"]["quaternion_wxyz"]
        assert math.isclose(sum(v * v for v in q), 1.0, rel_tol=1e-9)
    tum = [l for l in (out / "poses.tum").read_text().splitlines() if not l.startswith("#")]
    assert len(tum) == 12 and len(tum[0].split()) == 8


@pytest.mark.parametrize("queries,gmap", [
    ("track", "city.gmap"), ("missing", "city.gmap"), ("othercam", "city.gmap"), ("track", "cuboids.gmap"),
])
def test_noisy_oracle_is_accurate(gucr, city, tmp_path, queries, gmap):
    out = tmp_path / "O"
    run(gucr, "localise", "--oracle", "--map", city / gmap, city / "queries" / queries,
        "--out", out, "--noise-m", "0.3", "--label-error", "0.1", "--quiet")
    m = json.loads((out / "metrics.json").read_text())
    assert m["n_failed"] == 0
    # Tiny panoramas (128x64) give few hundred correspondences: decimetres, tenths of a degree.
    assert m["median_position_error_m"] < 0.3, m
    assert m["median_rotation_error_deg"] < 0.5, m
    # 10% wrong labels put those pixels in another building: at most ~90% within 3 m.
    assert 75.0 < m["pct_within_3m"] <= 92.0, m
    assert m["pct_within_0_5m"] < m["pct_within_1m"] <= m["pct_within_3m"]


def test_bad_inputs_name_the_file(gucr, city, tmp_path):
    missing = run(gucr, "localise", "--oracle", "--map", tmp_path / "nope.gmap",
                  city / "queries" / "track", "--out", tmp_path / "O", expect=1)
    assert "nope.gmap" in missing.stderr
    broken = tmp_path / "broken.gmap"
    data = bytearray((city / "city.gmap").read_bytes())
    data[len(data) // 2] ^= 0xFF
    broken.write_bytes(bytes(data))
    corrupt = run(gucr, "localise", "--oracle", "--map", broken, city / "queries" / "track",
                  "--out", tmp_path / "O", expect=1)
    assert "broken.gmap" in corrupt.stderr
    for flag, value in [("--noise-m", "-1"), ("--noise-m", "nan"), ("--label-error", "1.5")]:
        bad = run(gucr, "localise", "--oracle", "--map", city / "city.gmap", city / "queries" / "track",
                  "--out", tmp_path / "O", f"{flag}={value}", expect=1)
        assert flag in bad.stderr and value in bad.stderr.lower()
    # Queries of another city (other labels) are refused with an explanation.
    other = tmp_path / "other"
    run(gucr, "synth", "--preset", "tiny", "--seed", "8", "--out", other, "--quiet",
        "--database-frames", "2", "--query-frames", "2")
    foreign = run(gucr, "localise", "--oracle", "--map", city / "city.gmap",
                  other / "queries" / "track", "--out", tmp_path / "O", expect=1)
    assert "seed 8" in foreign.stderr and "same city" in foreign.stderr


def test_a_bad_query_is_reported_and_the_batch_goes_on(gucr, city, tmp_path):
    queries = tmp_path / "track"
    shutil.copytree(city / "queries" / "track", queries)
    labels = sorted((queries / "labels").glob("*.png"))
    labels[3].write_bytes(b"not a png")
    out = tmp_path / "O"
    run(gucr, "localise", "--oracle", "--map", city / "city.gmap", queries, "--out", out,
        "--quiet", expect=3)
    lines = [json.loads(l) for l in (out / "poses.jsonl").read_text().splitlines()]
    failed = [l for l in lines if l["status"] != "ok"]
    assert len(lines) == 12 and len(failed) == 1
    assert labels[3].name in failed[0]["reason"]
    assert json.loads((out / "metrics.json").read_text())["n_failed"] == 1
