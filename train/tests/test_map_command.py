"""``python -m gucr_train.map`` (what ``make map`` runs) as a user runs it: one
command from a dataset folder to a calibrated map that ``gucr localise`` opens,
starting from the shipped encoder, and its refusals."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from gucr_train.map import SHIPPED_ENCODER, _start_from
from gucr_train.model import build_model
from gucr_train.config import TrainConfig
from gucr_train.train import load_matching_weights

from .conftest import ROOT


def _map(args: list[str], gucr: Path, cwd: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(ROOT / "train"), "GUCR_BIN": str(gucr), "PYTHONUNBUFFERED": "1"}
    return subprocess.run([sys.executable, "-m", "gucr_train.map", *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=600)


def test_the_shipped_encoder_fits_the_fast_network():
    # Every tensor of the default network except the label-sized layers comes from it.
    assert SHIPPED_ENCODER.is_file()
    model = build_model(40, TrainConfig())
    loaded = load_matching_weights(model, SHIPPED_ENCODER)
    sized_by_labels = sum(1 for k, v in model.state_dict().items() if 40 in v.shape)
    assert loaded >= len(model.state_dict()) - sized_by_labels - 2
    meta = torch.load(SHIPPED_ENCODER, map_location="cpu", weights_only=False)["pretrain"]
    assert "gucr_train.pretrain" in " ".join(meta["command"] if isinstance(meta["command"], list) else [meta["command"]])


def test_where_a_run_starts(tmp_path):
    assert _start_from("shipped", []) == ["--init-from", str(SHIPPED_ENCODER)]
    assert _start_from("shipped", ["--recipe", "paper"]) == []
    assert _start_from("shipped", ["--recipe=previous"]) == []
    assert _start_from("none", []) == []
    assert _start_from("shipped", ["--init-from", "x.pt"]) == []  # the trainer option wins
    ckpt = tmp_path / "c.pt"
    ckpt.write_bytes(b"")
    assert _start_from(str(ckpt), []) == ["--init-from", str(ckpt)]
    with pytest.raises(FileNotFoundError, match="missing.pt does not exist"):
        _start_from(str(tmp_path / "missing.pt"), [])


def test_one_command_maps_a_city_and_localise_runs_it(tiny_city, gucr, tmp_path):
    out = tmp_path / "city.gmap"
    # The fast network at a small input so that 15 s of training takes a few steps.
    small = ["--input-width", "64", "--input-height", "32", "--holdout-every", "10", "--threads", "1", "--batch-size", "4"]
    proc = _map([str(tiny_city / "database"), str(out), "--minutes", "0.25", *small], gucr, tmp_path)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-4000:]
    assert "starting from the encoder" in proc.stderr and "tensors loaded" in proc.stdout + proc.stderr
    report = json.loads(proc.stdout.strip().splitlines()[-1])
    assert report["map"] == str(out) and out.is_file()
    assert report["onnx_max_abs_diff"] < 1e-3
    assert report["calibration"]["threshold_deg"] > 0 and report["calibration"]["frames"] >= 1
    work = Path(report["work"])
    assert (work / "checkpoint.pt").is_file() and (work / "log.csv").is_file() and (work / "log.png").is_file()

    info = subprocess.run([str(gucr), "map", "info", str(out)], capture_output=True, text=True, check=True).stdout
    assert "network" in info.lower()
    queries = tiny_city / "queries" / "track"
    loc = subprocess.run(
        [str(gucr), "localise", "--map", str(out), str(queries), "--out", str(tmp_path / "loc"), "--gt", str(queries), "--quiet"],
        capture_output=True, text=True,
    )
    # A 15-second network may fail queries (exit 3: partial) but the run completes and scores every query.
    assert loc.returncode in (0, 3), loc.stderr
    metrics = json.loads((tmp_path / "loc" / "metrics.json").read_text())
    assert metrics["mode"] == "network" and metrics["n_queries"] == len(list((queries / "images").iterdir()))

    # The same command again refuses to overwrite; --resume needs a checkpoint.
    again = _map([str(tiny_city / "database"), str(out), "--minutes", "0.25", *small], gucr, tmp_path)
    assert again.returncode == 2 and "--overwrite" in again.stderr
    fresh = _map([str(tiny_city / "database"), str(tmp_path / "other.gmap"), "--resume"], gucr, tmp_path)
    assert fresh.returncode == 2 and "does not exist" in fresh.stderr


def test_refusals_name_the_fix(tmp_path, gucr):
    proc = _map([str(tmp_path), str(tmp_path / "m.gmap")], gucr, tmp_path)
    assert proc.returncode == 2 and "not a dataset folder" in proc.stderr and "gucr synth" in proc.stderr
