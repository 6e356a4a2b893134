"""Export: ONNX (opset 17, TorchScript exporter), checked against PyTorch with
onnxruntime, then packed with the map into a ``.gmap`` that ``gucr localise`` runs.

Every loss exports, each to the network-contract output layout of what it
predicts (``docs/network.md``; :data:`LAYOUTS`):

* L5-LRec-Lab: ``labels_then_xyz_nchw``, the network as trained (logits +
  local whitened coordinates, unwhitened by gucr with the map's statistics);
* L4-Rec-Lab: ``labels_then_xyz_world_nchw``, logits + world coordinates;
* L1-Repr, L2-Rec, L3-Rec-Repr: ``xyz_world_nchw``, world coordinates only
  (their logit channels are not trained and are dropped);
* PoseNet: ``pose_nc``, ``[N, 7]``: camera centre then the camera_from_world
  quaternion ``w, x, y, z`` (``x_cam = R (X - c)``, the convention of
  ``losses.posenet_geometric``).

The world coordinates and the PoseNet centre are regressed in normalised units
(``train.Data.normalisation``): the exported graph bakes the affine map back
to metres in (``coord_mean + coord_scale * channels``, ``centre_mean +
centre_scale * position``), so the ONNX output is what the contract says.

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
#: The contract's output layout of each loss's exported network.
LAYOUTS = {
    "l1-repr": "xyz_world_nchw",
    "l2-rec": "xyz_world_nchw",
    "l3-rec-repr": "xyz_world_nchw",
    "l4-rec-lab": "labels_then_xyz_world_nchw",
    "l5-lrec-lab": "labels_then_xyz_nchw",
    "posenet": "pose_nc",
}
#: The ONNX output tensor's name per layout.
OUTPUT_NAMES = {
    "labels_then_xyz_nchw": OUTPUT_NAME,
    "labels_then_xyz_world_nchw": "labels_xyz_world",
    "xyz_world_nchw": "xyz_world",
    "pose_nc": "pose",
}
#: Losses that export (all of them).
EXPORTABLE = tuple(LAYOUTS)


class ExportError(RuntimeError):
    """The network cannot be exported or packed; the message says why and what to do."""


def contract_for(config: TrainConfig, num_labels: int) -> dict:
    """The network contract (``gucr_core::model::NetworkContract``) of a trained network.

    ``num_labels`` is the map's label count for every layout (the map checks
    it); only the layouts with labels output that many logit channels.
    """
    layout = LAYOUTS[config.loss]
    return {
        "input_width": config.input_width,
        "input_height": config.input_height,
        "channel_order": "rgb",
        "mean": list(MEAN),
        "std": list(STD),
        "resize": "area",
        "num_labels": num_labels,
        "output_layout": layout,
        "output_stride": config.output_stride,
        "input_name": INPUT_NAME,
        "output_name": OUTPUT_NAMES[layout],
    }


class WorldCoordinates(torch.nn.Module):
    """An L1-L4 network with world coordinates in metres: ``mean + scale * channels``.

    ``keep_logits``: L4's output keeps the ``num_labels`` logits in front
    (``labels_then_xyz_world_nchw``); L1-L3 give the 3 coordinates alone
    (``xyz_world_nchw``).
    """

    def __init__(self, model: torch.nn.Module, num_labels: int, coord_mean, coord_scale, keep_logits: bool):
        super().__init__()
        self.model, self.num_labels, self.keep_logits = model, num_labels, keep_logits
        self.register_buffer("mean_13hw", torch.as_tensor(coord_mean, dtype=torch.float32).reshape(1, 3, 1, 1).clone())
        self.register_buffer("scale_13hw", torch.as_tensor(coord_scale, dtype=torch.float32).reshape(1, 3, 1, 1).clone())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = self.model(x)
        xyz = self.mean_13hw + self.scale_13hw * out[:, self.num_labels : self.num_labels + 3]
        if self.keep_logits:
            return torch.cat([out[:, : self.num_labels], xyz], dim=1)
        return xyz


class DirectPose(torch.nn.Module):
    """PoseNet as ``[N, 7]``: camera centre in metres (``centre_mean + centre_scale * position``), then the quaternion."""

    def __init__(self, model: torch.nn.Module, centre_mean, centre_scale):
        super().__init__()
        self.model = model
        self.register_buffer("mean_13", torch.as_tensor(centre_mean, dtype=torch.float32).reshape(1, 3).clone())
        self.register_buffer("scale_13", torch.as_tensor(centre_scale, dtype=torch.float32).reshape(1, 3).clone())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        position, quaternion = self.model(x)
        return torch.cat([self.mean_13 + self.scale_13 * position, quaternion], dim=1)


def exported_module(model: torch.nn.Module, config: TrainConfig, num_labels: int, normalisation: dict | None) -> torch.nn.Module:
    """``model`` wrapped so that its output is in the layout of :func:`contract_for` (L5: itself)."""
    layout = LAYOUTS[config.loss]
    if layout == "labels_then_xyz_nchw":
        return model
    keys = ("centre_mean", "centre_scale") if layout == "pose_nc" else ("coord_mean", "coord_scale")
    missing = [k for k in keys if normalisation is None or k not in normalisation]
    if missing:
        raise ExportError(
            f"--loss {config.loss} regresses normalised {'camera centres' if layout == 'pose_nc' else 'world coordinates'}: "
            f"exporting needs the training data's normalisation ({', '.join(missing)} missing); export from a checkpoint "
            "(it holds them) or pass normalisation=Data.normalisation()"
        )
    if layout == "pose_nc":
        return DirectPose(model, normalisation["centre_mean"], normalisation["centre_scale"])
    return WorldCoordinates(model, num_labels, normalisation["coord_mean"], normalisation["coord_scale"], keep_logits=layout == "labels_then_xyz_world_nchw")


def export_onnx(
    model: torch.nn.Module,
    config: TrainConfig,
    num_labels: int,
    path: str | Path,
    check: bool = True,
    normalisation: dict | None = None,
) -> float:
    """Writes the ONNX model (batch dimension dynamic); returns the largest |ONNX - PyTorch| difference.

    The output is in the layout of :func:`contract_for` (see the module
    docs); L1-L4 and PoseNet need ``normalisation`` (``Data.normalisation()``,
    or a checkpoint's ``"normalisation"``). With ``check``, runs both on a
    seeded random batch of 2 and raises :class:`ExportError` when they differ
    by more than 1e-3.
    """
    if config.loss not in LAYOUTS:
        raise ExportError(f"--loss {config.loss}: no export for it (known: {', '.join(LAYOUTS)})")
    import onnx  # noqa: PLC0415

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    model = exported_module(model.eval().cpu(), config, num_labels, normalisation).eval()
    output_name = OUTPUT_NAMES[LAYOUTS[config.loss]]
    x = torch.randn(2, 3, config.input_height, config.input_width, generator=torch.Generator().manual_seed(0))
    torch.onnx.export(
        model,
        (x,),
        str(path),
        dynamo=False,
        opset_version=17,
        input_names=[INPUT_NAME],
        output_names=[output_name],
        dynamic_axes={INPUT_NAME: {0: "batch"}, output_name: {0: "batch"}},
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
    got = session.run([output_name], {INPUT_NAME: x.numpy()})[0]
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
    diff = export_onnx(model, config, num_labels, onnx_path, normalisation=state.get("normalisation"))
    contract = contract_for(config, num_labels)
    pack_map(map_path, onnx_path, contract, out_path, gucr_bin)
    return {"onnx": str(onnx_path), "map": str(out_path), "max_abs_diff": diff, "contract": contract, "layout": contract["output_layout"]}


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
