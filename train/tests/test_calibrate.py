"""The calibrated RANSAC threshold: a percentile of the network's held-out angular
errors, written into the map, and what ``gucr localise`` then runs with."""

import json
import subprocess

import numpy as np
import pytest
import torch

from gucr_train import losses as L
from gucr_train.calibrate import MAX_THRESHOLD_DEG, MIN_THRESHOLD_DEG, calibrate, holdout_frames, main
from gucr_train.data import DataError
from gucr_train.export import export_checkpoint
from gucr_train.train import normalise, predicted_scene, train

from .common import tiny_config

gucr = pytest.importorskip("gucr")


@pytest.fixture(scope="module")
def net_map(tiny_city, tiny_cache, tmp_path_factory, gucr):
    """A 30-step L5 network of the tiny city packed into a map (and its training run)."""
    out = tmp_path_factory.mktemp("calib")
    config = tiny_config(tiny_city, tiny_cache, out, max_steps=30)
    result = train(config)
    gmap = out / "net.gmap"
    export_checkpoint(result["checkpoint"], tiny_city / "city.gmap", gmap, str(gucr))
    return gmap, result


def _torch_angular_errors(result) -> np.ndarray:
    """The same errors computed in PyTorch from the cache (an independent route: no ONNX, no gucr)."""
    config, model, data = result["config"], result["model"].eval(), result["data"]
    ids = torch.from_numpy(data.holdout_idx)
    b = data.batch(ids)
    with torch.no_grad():
        scene, keep = predicted_scene(config, model(normalise(b["image"])), b, data)
    seen = torch.einsum("nij,nhwj->nhwi", b["rotation"], scene) + b["translation"][:, None, None, :]
    ang = L.angle_between(seen, data.bearings.expand_as(seen))
    return np.degrees(ang[keep].numpy())


def test_threshold_is_the_percentile_of_the_held_out_errors(net_map, tiny_city, tmp_path):
    gmap, result = net_map
    out = tmp_path / "cal.gmap"
    report = calibrate(gmap, tiny_city / "database", out, holdout_every=10, percentile=60)
    n = len(gucr.Dataset(str(tiny_city / "database")))
    assert report["frames"] == len(holdout_frames(n, 10)) == len(result["data"].holdout_idx)
    ours = _torch_angular_errors(result)
    want = float(np.clip(np.percentile(ours, 60), MIN_THRESHOLD_DEG, MAX_THRESHOLD_DEG))
    # The bindings resize the full image themselves; the cache holds the trainer's resize.
    assert report["threshold_deg"] == pytest.approx(want, rel=0.1)
    assert abs(report["pixels"] - ours.size) <= 0.05 * ours.size
    m = gucr.Map.open(str(out))
    assert m.ransac["threshold_deg"] == report["threshold_deg"]
    assert m.provenance["ransac"]["set_by"] == "gucr_train.calibrate"
    # Everything else travels: the network and its contract, the statistics.
    src = gucr.Map.open(str(gmap))
    assert m.network_onnx() == src.network_onnx() and m.network_contract == src.network_contract
    np.testing.assert_array_equal(m.instance_mean, src.instance_mean)
    assert src.ransac["threshold_deg"] == pytest.approx(0.22)


def test_localise_runs_with_the_maps_threshold_and_the_flag_overrides_it(net_map, tiny_city, tmp_path, gucr):
    gmap, _ = net_map
    cal = tmp_path / "cal.gmap"
    report = calibrate(gmap, tiny_city / "database", cal, holdout_every=10, percentile=75)
    queries = tiny_city / "queries" / "track"

    def run(*extra):
        out = tmp_path / f"loc{len(extra)}"
        p = subprocess.run([str(gucr), "localise", "--map", str(cal), str(queries), "--out", str(out), "--quiet", *extra],
                           capture_output=True, text=True)
        assert p.returncode in (0, 3), p.stderr
        return json.loads((out / "metrics.json").read_text())["ransac"]

    assert run()["threshold_deg"] == pytest.approx(report["threshold_deg"])
    assert run("--threshold-deg", "3.5")["threshold_deg"] == pytest.approx(3.5)
    paper = run("--paper")
    assert paper["threshold_deg"] == pytest.approx(0.22) and paper["adaptive"] is False


def test_a_map_without_a_network_is_refused(tiny_city, tmp_path, capsys):
    with pytest.raises(DataError, match="no network"):
        calibrate(tiny_city / "city.gmap", tiny_city / "database", tmp_path / "x.gmap")
    assert main([str(tiny_city / "city.gmap"), "--data", str(tiny_city / "database")]) == 1
    assert "no network" in capsys.readouterr().err
    assert not (tmp_path / "x.gmap").exists()
