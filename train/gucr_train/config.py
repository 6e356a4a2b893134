"""One dataclass holds every training option; the command line is generated from it.

The defaults are the CPU configuration that trains the committed default map
(``maps/default.gmap``) on the ``small`` synthetic preset in about half an
hour on 2 cores. The whole configuration is saved into every checkpoint and
into the exported ONNX model's metadata (key ``gucr_train_config``), so a map
can be traced to the run that made it.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from dataclasses import dataclass, field, fields
from typing import Any

#: The losses of the paper (Experiments), plus the PoseNet baseline.
LOSSES = ("l1-repr", "l2-rec", "l3-rec-repr", "l4-rec-lab", "l5-lrec-lab", "posenet")
#: Backbones of the fully convolutional network.
BACKBONES = ("tiny", "resnet18", "resnet50")
#: Output strides the network (and gucr's network contract) support.
STRIDES = (1, 4, 8)


@dataclass
class TrainConfig:
    """Every option of a training run (defaults: the CPU configuration)."""

    # --- data ---
    data: str = field(default="out/city/database", metadata={"help": "training dataset folder (gucr dataset layout)"})
    map: str = field(
        default="out/city/city.gmap",
        metadata={"help": "map with the instance whitening statistics; the exported network is added to it"},
    )
    cache: str = field(
        default="",
        metadata={"help": "training cache .npz at the network resolution (empty: <out>/cache.npz); built when missing"},
    )
    holdout_every: int = field(
        default=25, metadata={"help": "hold out every N-th frame of the dataset for the per-epoch check (0: none)"}
    )
    # --- network ---
    backbone: str = field(default="tiny", metadata={"help": "encoder", "choices": BACKBONES})
    pretrained: str = field(
        default="", metadata={"help": "local torchvision weights file for the encoder (no download; empty: random init)"}
    )
    input_width: int = field(default=256, metadata={"help": "network input width (360 degrees of the panorama)"})
    input_height: int = field(default=128, metadata={"help": "network input height"})
    output_stride: int = field(default=4, metadata={"help": "output is input/stride per dimension", "choices": STRIDES})
    head_channels: int = field(default=96, metadata={"help": "channels of the decoder (FCN skip fusion)"})
    tiny_width: int = field(default=32, metadata={"help": "base channel count of the tiny encoder"})
    dropout: float = field(
        default=0.0,
        metadata={"help": "2D dropout on the last features (the paper: 0.5; in a CPU budget it slows the coordinate regression)"},
    )
    # --- loss ---
    loss: str = field(default="l5-lrec-lab", metadata={"help": "training loss (paper: L1..L5; or PoseNet)", "choices": LOSSES})
    alpha: float = field(default=0.02, metadata={"help": "L3: weight of the reprojection term"})
    l4_weight: float = field(default=0.1, metadata={"help": "L4: weight of the scene-coordinate L2 against cross entropy"})
    l5_weight: float = field(
        default=2.0,
        metadata={"help": "L5: weight of the local-coordinate L2 against cross entropy (the paper: 0.5)"},
    )
    posenet_warmup: float = field(
        default=0.3,
        metadata={
            "help": "PoseNet: fraction of the training spent on the direct loss (position in the data's normalised "
            "units + rotation-matrix distance) before the geometric reprojection loss, which does not converge from "
            "random weights (Kendall & Cipolla 2017); 0: geometric from the start"
        },
    )
    class_balance: float = field(
        default=0.5,
        metadata={
            "help": "cross-entropy class weights freq^-P (0: plain cross entropy as in the paper; 0.5 lets the rare "
            "building instances be learnt within a CPU budget)"
        },
    )
    # --- optimisation ---
    lr: float = field(
        default=1e-3,
        metadata={"help": "Adam learning rate (the paper: 2e-4 for a pretrained ResNet-50; 1e-3 trains the tiny encoder from scratch in a CPU budget)"},
    )
    weight_decay: float = field(default=5e-4, metadata={"help": "Adam weight decay"})
    batch_size: int = field(default=8, metadata={"help": "images per step (per process under torchrun)"})
    epochs: int = field(default=12, metadata={"help": "passes over the training frames (sets max_steps when that is 0)"})
    max_steps: int = field(default=0, metadata={"help": "optimiser steps (0: epochs x steps per epoch)"})
    time_budget_s: float = field(
        default=0.0,
        metadata={
            "help": "stop after this many seconds of training; the decay then follows max(step/max_steps, time/budget) "
            "(0: off; for equal-time comparisons; not bit-reproducible)"
        },
    )
    # --- augmentation ---
    roll: bool = field(default=True, metadata={"help": "random horizontal roll of the panorama (= yaw rotation)"})
    jitter: float = field(default=0.2, metadata={"help": "colour jitter strength (brightness/contrast/saturation +-)"})
    # --- run ---
    seed: int = field(default=0, metadata={"help": "seed of every generator (init, shuffling, augmentation)"})
    device: str = field(default="auto", metadata={"help": "auto (CUDA when present), cpu or cuda"})
    threads: int = field(
        default=1,
        metadata={"help": "torch CPU threads (0: torch's default); 1 is fastest on a shared 2-core machine (15 vs 2.3 img/s measured)"},
    )
    out: str = field(default="out/train", metadata={"help": "folder for checkpoints, log.csv and the exports"})
    resume: str = field(default="", metadata={"help": "checkpoint to resume from (its config wins except out/resume)"})
    export_map: str = field(
        default="", metadata={"help": "after training, export ONNX and write this .gmap (map + network)"}
    )
    calibrate_percentile: float = field(
        default=75.0,
        metadata={
            "help": "after export, set the map's RANSAC inlier threshold to this percentile of the network's angular "
            "errors on the held-out frames (gucr_train.calibrate; 0: keep the map's threshold, the paper's 0.22 deg)"
        },
    )
    quiet: bool = field(default=False, metadata={"help": "no progress bar"})

    def validate(self) -> None:
        """Raises ``ValueError`` naming the option when a value is unusable."""
        if self.backbone not in BACKBONES:
            raise ValueError(f"--backbone {self.backbone!r}: choose one of {', '.join(BACKBONES)}")
        if self.loss not in LOSSES:
            raise ValueError(f"--loss {self.loss!r}: choose one of {', '.join(LOSSES)}")
        if self.output_stride not in STRIDES:
            raise ValueError(f"--output-stride {self.output_stride}: choose one of 1, 4, 8")
        if self.input_width % 8 or self.input_height % 8 or self.input_width <= 0 or self.input_height <= 0:
            raise ValueError(
                f"--input-width/--input-height {self.input_width}x{self.input_height}: both must be positive multiples of 8"
            )
        if self.batch_size < 1:
            raise ValueError(f"--batch-size {self.batch_size}: must be at least 1")
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"--dropout {self.dropout}: must be in [0, 1)")
        if self.lr <= 0:
            raise ValueError(f"--lr {self.lr}: must be positive")
        if not 0.0 <= self.posenet_warmup < 1.0:
            raise ValueError(f"--posenet-warmup {self.posenet_warmup}: must be in [0, 1)")
        if not 0.0 <= self.calibrate_percentile <= 100.0:
            raise ValueError(f"--calibrate-percentile {self.calibrate_percentile}: must be in [0, 100] (0: no calibration)")
        if self.epochs < 1 and self.max_steps < 1:
            raise ValueError("--epochs and --max-steps are both 0: give one of them")

    def to_dict(self) -> dict[str, Any]:
        """The configuration as a JSON-ready dict."""
        return dataclasses.asdict(self)

    def to_json(self) -> str:
        """The configuration as sorted JSON."""
        return json.dumps(self.to_dict(), sort_keys=True)

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> TrainConfig:
        """Builds a config from a dict, refusing unknown keys."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"unknown configuration keys {unknown}: this checkpoint is from another trainer version")
        return cls(**values)


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def build_parser(prog: str = "python -m gucr_train") -> argparse.ArgumentParser:
    """The argparse parser generated from :class:`TrainConfig` (every option shows its default)."""
    parser = argparse.ArgumentParser(
        prog=prog,
        description="Train the gucr network (panoptic labels + local whitened coordinates) and export it into a map.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    for f in fields(TrainConfig):
        meta = dict(f.metadata)
        help_text = meta.get("help", "")
        if f.type in (bool, "bool"):
            parser.add_argument(
                _flag(f.name), dest=f.name, action=argparse.BooleanOptionalAction, default=f.default, help=help_text
            )
            continue
        kind = {"int": int, "float": float, "str": str}.get(f.type if isinstance(f.type, str) else f.type.__name__, str)
        kwargs: dict[str, Any] = {"dest": f.name, "type": kind, "default": f.default, "help": help_text}
        if "choices" in meta:
            kwargs["choices"] = meta["choices"]
        parser.add_argument(_flag(f.name), **kwargs)
    return parser


def parse_args(argv: list[str] | None = None) -> TrainConfig:
    """Parses a command line into a validated :class:`TrainConfig`."""
    parser = build_parser()
    ns = parser.parse_args(argv)
    config = TrainConfig(**vars(ns))
    try:
        config.validate()
    except ValueError as e:
        parser.error(str(e))
    return config
