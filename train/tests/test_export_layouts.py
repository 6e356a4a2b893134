"""Every loss exports to a map that ``gucr localise`` runs: L1-L3 as world coordinates
(``xyz_world_nchw``), L4 as logits + world coordinates
(``labels_then_xyz_world_nchw``), PoseNet as a direct pose (``pose_nc``).

Each network is trained for two steps on the tiny city, exported (ONNX checked
against PyTorch), packed and run by the real binary on the 12 track queries.
"""

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from gucr_train.export import LAYOUTS, ExportError, contract_for, export_checkpoint, export_onnx
from gucr_train.losses import quaternion_to_matrix
from gucr_train.model import build_model
from gucr_train.train import normalise, train

from .common import tiny_config


def _config(tiny_city, tiny_cache, out, **kw):
    return tiny_config(tiny_city, tiny_cache, out, **{"max_steps": 2, **kw})


def _localise(gucr, gmap, queries, out):
    run = subprocess.run(
        [str(gucr), "localise", "--map", str(gmap), str(queries), "--out", str(out), "--gt", str(queries), "--quiet"],
        capture_output=True, text=True,
    )
    # An untrained network may fail queries (exit 2); every query still gets its record.
    assert run.returncode in (0, 3), run.stderr
    records = [json.loads(line) for line in (out / "poses.jsonl").read_text().splitlines()]
    return records, json.loads((out / "metrics.json").read_text()), json.loads((out / "run.json").read_text())


@pytest.mark.parametrize("loss", ["l1-repr", "l2-rec", "l3-rec-repr", "l4-rec-lab", "posenet"])
def test_each_loss_exports_a_map_that_gucr_localises(tiny_city, tiny_cache, tmp_path, gucr, loss):
    config = _config(tiny_city, tiny_cache, tmp_path, loss=loss)
    result = train(config)
    gmap = tmp_path / "net.gmap"
    info = export_checkpoint(result["checkpoint"], tiny_city / "city.gmap", gmap, str(gucr))
    layout = LAYOUTS[loss]
    assert info["layout"] == layout and info["max_abs_diff"] < 1e-3
    assert info["contract"] == contract_for(config, result["data"].num_labels)
    shown = subprocess.run([str(gucr), "map", "info", str(gmap)], capture_output=True, text=True, check=True).stdout
    assert f"layout {layout}" in shown, shown

    queries = tiny_city / "queries" / "track"
    records, metrics, run = _localise(gucr, gmap, queries, tmp_path / "loc")
    assert len(records) == 12 and all(r["status"] in ("ok", "failed") for r in records)
    assert run["options"]["output_layout"] == layout
    assert metrics["mode"] == "network" and metrics["n_queries"] == 12
    assert metrics["n_failed"] == sum(r["status"] != "ok" for r in records)
    if loss == "posenet":
        # A finite network output is always a pose: no RANSAC to fail.
        assert all(r["status"] == "ok" and r["num_inliers"] == 0 and r.get("quality") is None for r in records), records[0]
        assert metrics["n_pixels"] == 0
        _check_direct_pose(result, queries, records)
    else:
        # Two training steps rarely give a pose; a failure must be RANSAC's, not the run's.
        for r in records:
            if r["status"] != "ok":
                assert any(w in r["reason"] for w in ("no consensus", "degenerate", "too few")), r["reason"]
        # The localised queries' pixels are scored against the truth.
        assert (metrics["n_pixels"] > 0) == any(r["status"] == "ok" for r in records)


def _check_direct_pose(result, queries, records):
    """gucr's pose is PyTorch's: centre in metres, camera_from_world rotation (x_cam = R (X - c))."""
    from PIL import Image

    model = result["model"].eval()
    data = result["data"]
    by_name = {r["name"]: r for r in records}
    images = sorted((queries / "images").iterdir())[:3]
    for path in images:
        record = by_name[path.stem]
        rgb = torch.from_numpy(np.asarray(Image.open(path).convert("RGB"), np.float32) / 255.0).permute(2, 0, 1)[None]
        # The queries are 128x64: gucr's area resize to 64x32 is a 2x2 mean.
        assert rgb.shape[-2:] == (64, 128)
        with torch.no_grad():
            pos, quat = model(normalise(F.avg_pool2d(rgb, 2)))
        centre = (data.centre_mean + data.centre_scale * pos)[0].numpy()
        np.testing.assert_allclose(record["camera_centre"], centre, atol=1e-3 * max(1.0, np.abs(centre).max()))
        r_torch = quaternion_to_matrix(quat)[0].numpy()
        q = record["camera_from_world"]["quaternion_wxyz"]
        r_gucr = quaternion_to_matrix(torch.tensor([q], dtype=torch.float32))[0].numpy()
        np.testing.assert_allclose(r_gucr, r_torch, atol=1e-3)


def test_exports_in_metres_need_the_normalisation(tiny_city, tiny_cache, tmp_path):
    for loss in ("l2-rec", "posenet"):
        config = _config(tiny_city, tiny_cache, tmp_path, loss=loss)
        with pytest.raises(ExportError, match="normalisation"):
            export_onnx(build_model(17, config), config, 17, tmp_path / "x.onnx")


def test_the_world_wrapper_bakes_the_normalisation_in(tiny_city, tiny_cache, tmp_path):
    import onnxruntime as ort

    norm = {"coord_mean": torch.tensor([10.0, -20.0, 3.0]), "coord_scale": torch.tensor([2.0, 4.0, 0.5])}
    for loss, channels in (("l2-rec", 3), ("l4-rec-lab", 17 + 3)):
        config = _config(tiny_city, tiny_cache, tmp_path, loss=loss)
        torch.manual_seed(0)
        model = build_model(17, config).eval()
        path = tmp_path / f"{loss}.onnx"
        export_onnx(model, config, 17, path, normalisation=norm)
        x = torch.randn(1, 3, 32, 64, generator=torch.Generator().manual_seed(1))
        name = contract_for(config, 17)["output_name"]
        got = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"]).run([name], {"image": x.numpy()})[0]
        with torch.no_grad():
            raw = model(x).numpy()
        assert got.shape == (1, channels, 8, 16)
        want = norm["coord_mean"].numpy()[None, :, None, None] + norm["coord_scale"].numpy()[None, :, None, None] * raw[:, 17:20]
        np.testing.assert_allclose(got[:, -3:], want, rtol=1e-4, atol=1e-4)
        if loss == "l4-rec-lab":
            np.testing.assert_allclose(got[:, :17], raw[:, :17], atol=1e-4)
