"""One dataclass holds every training option; the command line is generated from it.

The defaults are the ``fast`` recipe: the per-city mapping step that trains
the committed default map (``maps/default.gmap``) on the ``small`` synthetic
preset in half an hour on 2 CPU cores. ``--recipe`` switches the whole set of
defaults (:data:`RECIPES`): ``previous`` is the CPU configuration before it
(zero padding, roll augmentation, a shared coordinate readout, the loss in
whitened units, the paper's decay), ``paper`` the paper's end-to-end recipe for
GPU users (dilated ResNet-50, 512x256, full resolution, 3000 epochs). Options
given on the command line win over the recipe's values. The whole
configuration is saved into every checkpoint and into the exported ONNX
model's metadata (key ``gucr_train_config``), so a map can be traced to the
run that made it.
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
PADDINGS = ("spherical", "zeros")
READOUTS = ("per-label", "shared")
COORD_LOSSES = ("metres", "whitened")
SCHEDULES = ("onecycle", "paper")

#: Named sets of defaults (``--recipe``); options given explicitly win. The
#: dataclass defaults below are ``fast``'s.
RECIPES: dict[str, dict[str, Any]] = {
    "fast": {},
    "previous": {
        "padding": "zeros", "elevation_input": False, "readout": "shared", "decoder_context": False,
        "coord_loss": "whitened", "schedule": "paper", "roll": True, "lr": 1e-3, "l5_weight": 2.0,
        "weight_decay": 5e-4,
    },
    "paper": {
        "backbone": "resnet50", "input_width": 512, "input_height": 256, "output_stride": 1, "head_channels": 256,
        "padding": "zeros", "elevation_input": False, "readout": "shared", "decoder_context": False,
        "coord_loss": "whitened", "schedule": "paper", "roll": True, "lr": 2e-4, "l5_weight": 0.5, "dropout": 0.5,
        "class_balance": 0.0, "batch_size": 14, "epochs": 3000, "weight_decay": 5e-4,
    },
}
#: Values of options that older trainer versions did not have: a checkpoint or
#: map config without them was trained like this.
LEGACY_VALUES: dict[str, Any] = {
    "recipe": "previous", "padding": "zeros", "elevation_input": False, "readout": "shared",
    "readout_channels": 32, "decoder_context": False, "init_from": "", "freeze_encoder": False, "coord_loss": "whitened", "schedule": "paper", "warmup": 0.0,
}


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
    recipe: str = field(
        default="fast",
        metadata={"help": "set of defaults: fast (per-city mapping on a CPU), previous (the CPU recipe before it), "
                          "paper (the paper's end-to-end recipe, for GPUs); explicit options win", "choices": tuple(RECIPES)},
    )
    # --- network ---
    backbone: str = field(default="tiny", metadata={"help": "encoder", "choices": BACKBONES})
    pretrained: str = field(
        default="", metadata={"help": "local torchvision weights file for the encoder (no download; empty: random init)"}
    )
    init_from: str = field(
        default="",
        metadata={"help": "checkpoint (.pt) whose encoder/decoder weights start this run, e.g. an encoder trained on "
                          "other cities; layers whose shape depends on the label table start fresh"},
    )
    input_width: int = field(default=256, metadata={"help": "network input width (360 degrees of the panorama)"})
    input_height: int = field(default=128, metadata={"help": "network input height"})
    output_stride: int = field(default=4, metadata={"help": "output is input/stride per dimension", "choices": STRIDES})
    head_channels: int = field(default=96, metadata={"help": "channels of the decoder (FCN skip fusion)"})
    tiny_width: int = field(default=32, metadata={"help": "base channel count of the tiny encoder"})
    padding: str = field(
        default="spherical",
        metadata={"help": "3x3 convolution padding: spherical (azimuth wraps, poles continue; yaw-equivariant) or zeros",
                  "choices": PADDINGS},
    )
    elevation_input: bool = field(
        default=True, metadata={"help": "give the encoder (tiny) and the decoder each pixel's latitude as a channel"}
    )
    decoder_context: bool = field(
        default=True, metadata={"help": "a residual dilated 3x3 convolution after the decoder's fusion (wider context)"}
    )
    readout: str = field(
        default="per-label",
        metadata={"help": "coordinate readout: per-label (a linear readout per label on shared features) or shared",
                  "choices": READOUTS},
    )
    freeze_encoder: bool = field(
        default=False,
        metadata={"help": "keep the encoder fixed (with --init-from a pretrained one, python -m gucr_train.pretrain): "
                          "train only the decoder and readouts, as ACE trains only its head"},
    )
    readout_channels: int = field(default=32, metadata={"help": "features under the per-label coordinate readout"})
    dropout: float = field(
        default=0.0,
        metadata={"help": "2D dropout on the last features (the paper: 0.5; in a CPU budget it slows the coordinate regression)"},
    )
    # --- loss ---
    loss: str = field(default="l5-lrec-lab", metadata={"help": "training loss (paper: L1..L5; or PoseNet)", "choices": LOSSES})
    alpha: float = field(default=0.02, metadata={"help": "L3: weight of the reprojection term"})
    l4_weight: float = field(default=0.1, metadata={"help": "L4: weight of the scene-coordinate L2 against cross entropy"})
    l5_weight: float = field(
        default=1.0,
        metadata={"help": "L5: weight of the coordinate term against cross entropy (the paper: 0.5, in whitened units)"},
    )
    coord_loss: str = field(
        default="metres",
        metadata={"help": "L5's coordinate term: metres (Euclidean error of the unwhitened point, W_l dC) or whitened "
                          "(the paper's, in local whitened units)", "choices": COORD_LOSSES},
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
        default=2e-3,
        metadata={"help": "Adam learning rate (the paper: 2e-4 for a pretrained ResNet-50; 1e-3 trains the tiny encoder from scratch in a CPU budget)"},
    )
    weight_decay: float = field(default=0.0, metadata={"help": "Adam weight decay (L2; the paper: 5e-4)"})
    schedule: str = field(
        default="onecycle",
        metadata={"help": "learning rate: onecycle (linear warm-up, then cosine to 0 at the end of the steps or the "
                          "time budget) or paper ((1 - p)^0.9 squared)", "choices": SCHEDULES},
    )
    warmup: float = field(default=0.03, metadata={"help": "onecycle: fraction of the training spent warming up"})
    batch_size: int = field(default=8, metadata={"help": "images per step (per process under torchrun)"})
    epochs: int = field(
        default=0,
        metadata={"help": "passes over the training frames (sets max_steps when that is 0); 0: 12, or as many as "
                          "the time budget allows when --time-budget-s is given"},
    )
    max_steps: int = field(default=0, metadata={"help": "optimiser steps (0: epochs x steps per epoch)"})
    time_budget_s: float = field(
        default=0.0,
        metadata={
            "help": "stop after this many seconds of training; the decay then follows max(step/max_steps, time/budget) "
            "(0: off; for equal-time comparisons; not bit-reproducible)"
        },
    )
    checkpoint_every_s: float = field(
        default=600.0,
        metadata={"help": "also write the checkpoint every N seconds within an epoch (0: only at epoch ends), so that "
                          "a stopped run of long epochs loses at most this much; --resume continues mid-epoch exactly"},
    )
    # --- augmentation ---
    roll: bool = field(
        default=False,
        metadata={"help": "random horizontal roll of the panorama (= yaw rotation); spherical padding makes the "
                          "network yaw-equivariant without it"},
    )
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
        if self.epochs < 0 or self.max_steps < 0:
            raise ValueError("--epochs and --max-steps must not be negative")
        if self.recipe not in RECIPES:
            raise ValueError(f"--recipe {self.recipe!r}: choose one of {', '.join(RECIPES)}")
        if self.padding not in PADDINGS:
            raise ValueError(f"--padding {self.padding!r}: choose one of {', '.join(PADDINGS)}")
        if self.readout not in READOUTS:
            raise ValueError(f"--readout {self.readout!r}: choose one of {', '.join(READOUTS)}")
        if self.coord_loss not in COORD_LOSSES:
            raise ValueError(f"--coord-loss {self.coord_loss!r}: choose one of {', '.join(COORD_LOSSES)}")
        if self.schedule not in SCHEDULES:
            raise ValueError(f"--schedule {self.schedule!r}: choose one of {', '.join(SCHEDULES)}")
        if not 0.0 <= self.warmup < 1.0:
            raise ValueError(f"--warmup {self.warmup}: must be in [0, 1)")
        if self.readout_channels < 1:
            raise ValueError(f"--readout-channels {self.readout_channels}: must be at least 1")
        if self.time_budget_s < 0:
            raise ValueError(f"--time-budget-s {self.time_budget_s}: must not be negative")

    def planned_epochs(self) -> int:
        """Passes over the data when ``max_steps`` is 0: ``epochs``, or 12 (no budget) / unbounded (a time budget)."""
        if self.epochs > 0:
            return self.epochs
        return 1_000_000 if self.time_budget_s > 0 else 12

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
        # Options an older trainer did not have: it trained as LEGACY_VALUES say.
        merged = {k: v for k, v in LEGACY_VALUES.items() if k not in values}
        merged.update(values)
        return cls(**merged)

    @classmethod
    def for_recipe(cls, recipe: str, **overrides: Any) -> TrainConfig:
        """The defaults of ``recipe`` (:data:`RECIPES`), then ``overrides``."""
        if recipe not in RECIPES:
            raise ValueError(f"--recipe {recipe!r}: choose one of {', '.join(RECIPES)}")
        values = dict(RECIPES[recipe])
        values.update(overrides)
        return cls(recipe=recipe, **values)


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
    # A first pass finds the recipe; its values become the defaults, so that explicit options still win.
    recipe = parser.parse_known_args(argv)[0].recipe
    parser.set_defaults(**RECIPES.get(recipe, {}))
    ns = parser.parse_args(argv)
    config = TrainConfig(**vars(ns))
    try:
        config.validate()
    except ValueError as e:
        parser.error(str(e))
    return config
