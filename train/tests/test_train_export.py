"""A short training run lowers the loss; checkpoints resume; the export agrees with
PyTorch in onnxruntime and the exported map runs in ``gucr localise``."""

import csv
import json
import os
import socket
import subprocess

import numpy as np
import pytest
import torch

from gucr_train.export import contract_for, export_checkpoint
from gucr_train.model import build_model
from gucr_train.plot import plot
from gucr_train.train import Data, compute_loss, normalise, train
from gucr_train.data import load_cache

from .common import tiny_config


_config = tiny_config


def _train_loss(model, config, data):
    """Mean loss over the training frames with batch statistics (dropout is 0 here), no augmentation."""
    model.train()
    with torch.no_grad():
        b = data.batch(torch.from_numpy(data.train_idx))
        out = model(normalise(b["image"]))
        return float(compute_loss(config, out, b, data, data.bearings))


@pytest.mark.parametrize("loss", ["l5-lrec-lab", "l2-rec", "l1-repr", "posenet"])
def test_thirty_steps_lower_the_loss(tiny_city, tiny_cache, tmp_path, loss):
    config = _config(tiny_city, tiny_cache, tmp_path, loss=loss, max_steps=30, dropout=0.0, jitter=0.0, roll=False)
    data = Data(load_cache(tiny_cache, 64, 32, 4), config.holdout_every)
    torch.manual_seed(config.seed)
    before = _train_loss(build_model(data.num_labels, config), config, data)
    result = train(config)
    after = _train_loss(result["model"], config, data)
    assert after < 0.9 * before, (before, after)
    rows = list(csv.DictReader((tmp_path / "log.csv").open()))
    assert int(rows[-1]["step"]) == 30 and float(rows[-1]["lr"]) == 0.0
    assert (tmp_path / "checkpoint.pt").exists()


def test_posenet_warm_up_lowers_the_direct_loss(tiny_city, tiny_cache, tmp_path):
    from gucr_train import losses as L

    config = _config(tiny_city, tiny_cache, tmp_path, loss="posenet", max_steps=30, posenet_warmup=0.99, jitter=0.0, roll=False)
    data = Data(load_cache(tiny_cache, 64, 32, 4), config.holdout_every)

    def direct(model):
        model.train()
        with torch.no_grad():
            b = data.batch(torch.from_numpy(data.train_idx))
            pos, quat = model(normalise(b["image"]))
            centre = data.centre_mean + data.centre_scale * pos
            gt = -torch.einsum("nji,nj->ni", b["rotation"], b["translation"])
            return float(L.posenet_direct(centre, quat, gt, b["rotation"], data.centre_scale))

    torch.manual_seed(config.seed)
    before = direct(build_model(data.num_labels, config))
    after = direct(train(config)["model"])
    assert after < 0.8 * before, (before, after)


def test_resume_continues_the_run_exactly(tiny_city, tiny_cache, tmp_path):
    whole = train(_config(tiny_city, tiny_cache, tmp_path / "whole", epochs=2))
    train(_config(tiny_city, tiny_cache, tmp_path / "split", epochs=2), stop_after_epoch=0)
    ckpt = tmp_path / "split" / "checkpoint.pt"
    assert torch.load(ckpt, weights_only=False)["epoch"] == 0
    resumed = train(_config(tiny_city, tiny_cache, tmp_path / "split", epochs=2, resume=str(ckpt)))
    assert resumed["history"][-1]["step"] == whole["history"][-1]["step"]
    for a, b in zip(whole["model"].state_dict().values(), resumed["model"].state_dict().values()):
        assert torch.equal(a, b)


def test_resume_continues_a_run_stopped_within_an_epoch(tiny_city, tiny_cache, tmp_path):
    # Batches of 2 give several steps per epoch; the stop falls inside the second epoch.
    kwargs = {"epochs": 2, "batch_size": 2}
    whole = train(_config(tiny_city, tiny_cache, tmp_path / "whole", **kwargs))
    per_epoch = whole["history"][0]["step"]
    assert per_epoch >= 3
    stop = per_epoch + 1
    train(_config(tiny_city, tiny_cache, tmp_path / "split", **kwargs), stop_after_step=stop)
    ckpt = tmp_path / "split" / "checkpoint.pt"
    state = torch.load(ckpt, weights_only=False)
    assert state["step"] == stop and state["epoch"] == 1 and state["within_epoch"]["next_start"] == 2
    resumed = train(_config(tiny_city, tiny_cache, tmp_path / "split", **kwargs, resume=str(ckpt)))
    assert [r["step"] for r in resumed["history"]] == [r["step"] for r in whole["history"]]
    assert resumed["history"][-1]["train_loss"] == pytest.approx(whole["history"][-1]["train_loss"])
    for a, b in zip(whole["model"].state_dict().values(), resumed["model"].state_dict().values()):
        assert torch.equal(a, b)


def test_export_matches_pytorch_and_the_map_localises(tiny_city, tiny_cache, tmp_path, gucr):
    config = _config(tiny_city, tiny_cache, tmp_path, max_steps=6)
    result = train(config)
    gmap = tmp_path / "net.gmap"
    info = export_checkpoint(result["checkpoint"], tiny_city / "city.gmap", gmap, str(gucr))
    assert info["max_abs_diff"] < 1e-4
    assert gmap.is_file()
    import onnx

    meta = {p.key: p.value for p in onnx.load(info["onnx"]).metadata_props}
    assert json.loads(meta["gucr_train_config"])["max_steps"] == 6
    assert json.loads(meta["gucr_contract"]) == contract_for(config, result["data"].num_labels)
    out = tmp_path / "loc"
    queries = tiny_city / "queries" / "track"
    run = subprocess.run(
        [str(gucr), "localise", "--map", str(gmap), str(queries), "--out", str(out), "--gt", str(queries), "--quiet"],
        capture_output=True, text=True,
    )
    # An untrained network may fail some queries (exit 2); every query still has its record.
    assert run.returncode in (0, 3), run.stderr
    records = [json.loads(line) for line in (out / "poses.jsonl").read_text().splitlines()]
    assert len(records) == 12 and all(r["status"] for r in records)
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["mode"] == "network" and metrics["n_queries"] == 12
    assert metrics["n_failed"] == sum(r["status"] != "ok" for r in records)


def test_plot_draws_the_log(tiny_city, tiny_cache, tmp_path):
    train(_config(tiny_city, tiny_cache, tmp_path, max_steps=6, epochs=2))
    png = plot(tmp_path / "log.csv", tmp_path / "log.png")
    from PIL import Image

    with Image.open(png) as im:
        assert im.size == (1000, 400)
        colours = {tuple(c) for c in np.asarray(im.convert("RGB")).reshape(-1, 3).tolist()}
    # The training and held-out losses are drawn in their colours.
    assert {(31, 119, 180), (255, 127, 14)} <= colours


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_ddp_code_path_runs_with_one_gloo_process(tiny_city, tiny_cache, tmp_path, monkeypatch):
    for k, v in {"LOCAL_RANK": "0", "RANK": "0", "WORLD_SIZE": "1", "MASTER_ADDR": "127.0.0.1", "MASTER_PORT": str(_free_port())}.items():
        monkeypatch.setenv(k, v)
    result = train(_config(tiny_city, tiny_cache, tmp_path, max_steps=3))
    assert result["history"][-1]["step"] == 3
    assert not torch.distributed.is_initialized()


def test_evaluate_reports_pixel_accuracy_and_posenet_pose_errors(tiny_city, tiny_cache, tmp_path):
    from gucr_train.evaluate import evaluate_checkpoint

    queries = tiny_city / "queries" / "track"
    for loss in ("l5-lrec-lab", "posenet"):
        result = train(_config(tiny_city, tiny_cache, tmp_path / loss, loss=loss, max_steps=4))
        m = evaluate_checkpoint(result["checkpoint"], queries, tiny_city / "city.gmap")
        assert m["frames"] == 12 and m["loss"] == loss
        if loss == "posenet":
            assert m["median_position_m"] > 0 and 0 <= m["median_rotation_deg"] <= 180 and m["mean_loss"] > 0
        else:
            assert m["pct_within_0_5m"] is None or 0 <= m["pct_within_0_5m"] <= 100
            assert m["median_position_m"] is None
