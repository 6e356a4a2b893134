"""Export: ONNX (opset 17, TorchScript exporter), checked against PyTorch with
onnxruntime, then packed with the map into a ``.gmap`` that ``gucr localise`` runs.

The network contract (``docs/network.md``) carries no free-form fields, so the
training configuration travels in the ONNX model's metadata
(``metadata_props``: ``gucr_train_config``, JSON) inside the map.

    python -m gucr_train.export CHECKPOINT --map MAP --out NEW.gmap [--gucr BIN]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import torch

from .config import TrainConfig
from .model import build_model
from .train import MEAN, STD

INPUT_NAME = "image"
OUTPUT_NAME = "labels_xyz"
#: Losses whose network has gucr's ``labels_then_xyz_nchw`` output (logits + local whitened coordinates).
EXPORTABLE = ("l5-lrec-lab",)


class ExportError(RuntimeError):
    """The network cannot be exported or packed; the message says why and what to do."""


def contract_for(config: TrainConfig, num_labels: int) -> dict:
    """The network contract (``gucr_core::model::NetworkContract``) of a trained network."""
    return {
        "input_width": config.input_width,
        "input_height": config.input_height,
        "channel_order": "rgb",
        "mean": list(MEAN),
        "std": list(STD),
        "resize": "area",
        "num_labels": num_labels,
        "output_layout": "labels_then_xyz_nchw",
        "output_stride": config.output_stride,
        "input_name": INPUT_NAME,
        "output_name": OUTPUT_NAME,
    }


def export_onnx(model: torch.nn.Module, config: TrainConfig, num_labels: int, path: str | Path, check: bool = True) -> float:
    """Writes the ONNX model (batch dimension dynamic); returns the largest |ONNX - PyTorch| difference.

    With ``check``, runs both on a seeded random batch of 2 and raises
    :class:`ExportError` when they differ by more than 1e-3.
    """
    if config.loss not in EXPORTABLE:
        raise ExportError(
            f"--loss {config.loss} predicts {'a pose' if config.loss == 'posenet' else 'world scene coordinates'}, "
            "but gucr's network contract has one output layout (labels_then_xyz_nchw: label logits + local "
            "whitened coordinates); train with --loss l5-lrec-lab to make a map gucr can run"
        )
    import onnx  # noqa: PLC0415

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    model = model.eval().cpu()
    x = torch.randn(2, 3, config.input_height, config.input_width, generator=torch.Generator().manual_seed(0))
    torch.onnx.export(
        model,
        (x,),
        str(path),
        dynamo=False,
        opset_version=17,
        input_names=[INPUT_NAME],
        output_names=[OUTPUT_NAME],
        dynamic_axes={INPUT_NAME: {0: "batch"}, OUTPUT_NAME: {0: "batch"}},
    )
    proto = onnx.load(str(path))
    onnx.helper.set_model_props(
        proto,
        {"gucr_train_config": config.to_json(), "gucr_contract": json.dumps(contract_for(config, num_labels))},
    )
    onnx.checker.check_model(proto)
    onnx.save(proto, str(path))
    if not check:
        return float("nan")
    import onnxruntime as ort  # noqa: PLC0415

    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    got = session.run([OUTPUT_NAME], {INPUT_NAME: x.numpy()})[0]
    with torch.no_grad():
        want = model(x).numpy()
    if got.shape != want.shape:
        raise ExportError(f"{path}: ONNX output shape {got.shape} differs from PyTorch's {want.shape}")
    diff = float(np.abs(got - want).max())
    if not diff <= 1e-3:
        raise ExportError(f"{path}: ONNX output differs from PyTorch by {diff} (> 1e-3)")
    return diff


def find_gucr(explicit: str = "") -> str:
    """The gucr binary: ``explicit``, ``$GUCR_BIN``, the repo's target/{release,debug}/gucr, or PATH."""
    candidates = [explicit, os.environ.get("GUCR_BIN", "")]
    repo = Path(__file__).resolve().parents[2]
    candidates += [str(repo / "target" / "release" / "gucr"), str(repo / "target" / "debug" / "gucr"), shutil.which("gucr") or ""]
    for c in candidates:
        if c and Path(c).is_file() and os.access(c, os.X_OK):
            return c
    raise ExportError("no gucr binary found: build it (cargo build --release -p gucr-cli) or set GUCR_BIN")


def pack_map(map_path: str | Path, onnx_path: str | Path, contract: dict, out_path: str | Path, gucr_bin: str = "") -> Path:
    """Writes ``out_path``: ``map_path`` with the network added.

    Uses ``gucr.Map.add_network`` from the bindings when installed, otherwise
    ``gucr map add-network`` (which loads the model and checks it against the
    contract before writing).
    """
    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    contract_path = Path(onnx_path).with_suffix(".contract.json")
    contract_path.write_text(json.dumps(contract, indent=2) + "\n")
    try:
        import gucr  # noqa: PLC0415

        if hasattr(gucr, "Map") and hasattr(gucr.Map, "add_network"):
            gucr.Map.add_network(str(map_path), str(onnx_path), contract, str(out_path), overwrite=True)
            return out_path
    except ImportError:
        pass
    cmd = [find_gucr(gucr_bin), "map", "add-network", str(map_path), "--onnx", str(onnx_path), "--contract", str(contract_path), "--out", str(out_path), "--overwrite"]
    run = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if run.returncode != 0:
        raise ExportError(f"{' '.join(cmd)} failed ({run.returncode}):\n{run.stderr.strip()}")
    return out_path


def export_checkpoint(checkpoint: str | Path, map_path: str | Path, out_path: str | Path, gucr_bin: str = "") -> dict:
    """Loads a checkpoint, exports ONNX next to ``out_path`` and packs the map."""
    state = torch.load(checkpoint, map_location="cpu", weights_only=False)
    config = TrainConfig.from_dict(state["config"])
    num_labels = int(state["num_labels"])
    model = build_model(num_labels, replace_pretrained(config))
    model.load_state_dict(state["model"])
    out_path = Path(out_path)
    onnx_path = out_path.with_suffix(".onnx")
    diff = export_onnx(model, config, num_labels, onnx_path)
    contract = contract_for(config, num_labels)
    pack_map(map_path, onnx_path, contract, out_path, gucr_bin)
    return {"onnx": str(onnx_path), "map": str(out_path), "max_abs_diff": diff, "contract": contract}


def replace_pretrained(config: TrainConfig) -> TrainConfig:
    """The config without ``pretrained`` (the checkpoint already holds the weights)."""
    from dataclasses import replace  # noqa: PLC0415

    return replace(config, pretrained="")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m gucr_train.export", description=__doc__.split("\n\n")[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("checkpoint", help="checkpoint.pt written by training")
    parser.add_argument("--map", required=True, help="map the network was trained for (its statistics)")
    parser.add_argument("--out", required=True, help="the .gmap to write (the .onnx and .contract.json go next to it)")
    parser.add_argument("--gucr", default="", help="gucr binary (default: $GUCR_BIN, target/, PATH)")
    args = parser.parse_args(argv)
    try:
        result = export_checkpoint(args.checkpoint, args.map, args.out, args.gucr)
    except (ExportError, FileNotFoundError) as e:
        print(f"gucr_train.export: error: {e}", file=sys.stderr)
        return 1
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
