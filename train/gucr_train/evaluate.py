"""``python -m gucr_train.evaluate CHECKPOINT --queries DIR --map MAP``: a trained network on a query set.

Prints JSON: the % of kept pixels within 0.5 / 1 m of the truth (kept: the
pixels gucr would use, see ``train.predicted_scene``; L1-L3 use the true
instance mask, as the paper's "GT mask"), the label accuracy, and for PoseNet
the median / 95th-percentile position and rotation errors of its direct pose.
It scores the checkpoint in PyTorch on the trainer's cache; every loss also
exports to a map (``gucr_train.export``) whose poses ``gucr localise``
measures, as ``train/compare.sh`` does for L5, L2 and PoseNet.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from .config import TrainConfig
from .data import build_cache, load_cache
from .model import build_model
from .train import Data, evaluate


def evaluate_checkpoint(checkpoint: str | Path, queries: str | Path, map_path: str | Path, cache: str | Path = "") -> dict:
    """Metrics of ``checkpoint`` on every frame of the dataset folder ``queries``."""
    state = torch.load(checkpoint, map_location="cpu", weights_only=False)
    config = replace(TrainConfig.from_dict(state["config"]), pretrained="")
    cache = Path(cache) if cache else Path(checkpoint).with_name(f"cache-{Path(queries).name}.npz")
    if not cache.exists():
        build_cache(queries, map_path, cache, config.input_width, config.input_height, config.output_stride, progress=False)
    data = Data(load_cache(cache, config.input_width, config.input_height, config.output_stride), holdout_every=0)
    if "normalisation" in state:
        data.set_normalisation(state["normalisation"])
    elif config.loss != "l5-lrec-lab":
        raise ValueError(f"{checkpoint} has no coordinate normalisation: retrain it with this trainer version")
    model = build_model(int(state["num_labels"]), config)
    model.load_state_dict(state["model"])
    metrics = evaluate(config, model, data, np.arange(len(data.rgb)), torch.device("cpu"))
    out = {k.replace("holdout_", "mean_" if k == "holdout_loss" else ""): (None if v != v else v) for k, v in metrics.items()}
    out.update({"checkpoint": str(checkpoint), "queries": str(queries), "loss": config.loss, "frames": len(data.rgb),
                "step": state["step"], "elapsed_s": state.get("elapsed_s")})
    return out


def main(argv: list[str] | None = None) -> int:
    """Command-line entry point."""
    parser = argparse.ArgumentParser(prog="python -m gucr_train.evaluate", description=__doc__.split("\n\n")[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("checkpoint")
    parser.add_argument("--queries", required=True, help="query dataset folder with ground truth")
    parser.add_argument("--map", required=True, help="the map the network was trained for")
    parser.add_argument("--cache", default="", help="cache of the query set (default: next to the checkpoint)")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    try:
        result = evaluate_checkpoint(args.checkpoint, args.queries, args.map, args.cache)
    except (OSError, ValueError) as e:
        print(f"gucr_train.evaluate: error: {e}", file=sys.stderr)
        return 1
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
