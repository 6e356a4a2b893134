"""Trains the generic encoder once, on several cities: ACE's split for gucr.

    python -m gucr_train.pretrain DATASET [DATASET ...] --out DIR [--minutes 120] [--resume] [TRAINER OPTIONS...]

ACE (Brachmann et al., CVPR 2023) maps a scene in minutes because its encoder
is trained once, on many scenes, and only a small head is trained per scene.
This is that one-time step. Every dataset (a database folder, synthetic or
imported) gets its whitening statistics and training cache in ``DIR``; the
caches are merged into one label table -- classes of the same name shared,
each city's building instances its own labels (the per-label readouts keep one
regressor per building, as ACE keeps one head per scene) -- and the ``fast``
network is trained on the merged frames for the time budget, with a
checkpoint every epoch and every 10 minutes within one (``--resume``
continues it exactly, mid-epoch too). The per-city step then
starts from it:

    python -m gucr_train.map CITY OUT.gmap --minutes 30 --init-from DIR/checkpoint.pt --freeze-encoder

which loads the encoder and decoder (every layer whose shape does not depend on
the label table) and trains the decoder and the city's readouts. The
checkpoint records the datasets and the command in ``DIR/pretrain.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np


class PretrainError(Exception):
    """The datasets cannot be merged; the message names the dataset and the fix."""


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m gucr_train.pretrain",
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
        epilog="Any other option is passed to the trainer (python -m gucr_train --help).",
    )
    p.add_argument("data", nargs="+", help="database dataset folders (gucr dataset layout), one per city")
    p.add_argument("--out", required=True, help="work folder: statistics, caches, merged cache, checkpoint, log")
    p.add_argument("--minutes", type=float, default=120.0, help="wall-clock training budget")
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its checkpoint")
    return p


def merge_caches(caches: list[dict[str, np.ndarray]], label_names: list[list[str]]) -> dict[str, np.ndarray]:
    """One training cache of several cities' caches (same geometry).

    Non-instance labels of the same name become one label (sky is sky in every
    city); every instance of every city gets a label of its own. Frames keep
    their order, city after city; their names are prefixed with the city's index.
    """
    if not caches:
        raise PretrainError("no caches to merge")
    geometry = caches[0]["geometry"]
    names: list[str] = []
    is_instance: list[bool] = []
    by_class: dict[str, int] = {}
    luts = []
    inst_labels, means, unwh, wh = [], [], [], []
    for k, (cache, lnames) in enumerate(zip(caches, label_names)):
        if list(cache["geometry"]) != list(geometry):
            raise PretrainError(f"city {k}: cache geometry {list(cache['geometry'])} differs from {list(geometry)}")
        if not np.allclose(cache["bearings"], caches[0]["bearings"]):
            raise PretrainError(f"city {k}: the output bearings differ (another camera model): map it separately")
        n = int(cache["num_labels"])
        if len(lnames) != n:
            raise PretrainError(f"city {k}: {len(lnames)} label names for {n} labels")
        inst = cache["is_instance"].astype(bool)
        lut = np.full(n, -1, np.int64)
        for i in range(n):
            if inst[i]:
                lut[i] = len(names)
                names.append(f"{k}:{lnames[i]}")
                is_instance.append(True)
            elif lnames[i] in by_class:
                lut[i] = by_class[lnames[i]]
            else:
                lut[i] = by_class[lnames[i]] = len(names)
                names.append(lnames[i])
                is_instance.append(False)
        luts.append(lut)
        inst_labels.append(lut[cache["instance_labels"]])
        means.append(cache["instance_mean"])
        unwh.append(cache["instance_unwhitening"])
        wh.append(cache["instance_whitening"])

    def remap(labels: np.ndarray, lut: np.ndarray) -> np.ndarray:
        out = np.full(labels.shape, -1, labels.dtype)
        ok = labels >= 0
        out[ok] = lut[labels[ok]]
        return out

    cat = lambda key: np.concatenate([c[key] for c in caches])  # noqa: E731
    return {
        "rgb": cat("rgb"),
        "labels": np.concatenate([remap(c["labels"], lut) for c, lut in zip(caches, luts)]).astype(np.int16),
        "scene": cat("scene"),
        "local": cat("local"),
        "rotation": cat("rotation"),
        "translation": cat("translation"),
        "bearings": caches[0]["bearings"],
        "version": caches[0]["version"],
        "names": np.array([f"{k}/{n}" for k, c in enumerate(caches) for n in c["names"]]),
        "num_labels": np.int64(len(names)),
        "is_instance": np.array(is_instance, bool),
        "instance_labels": np.concatenate(inst_labels),
        "instance_mean": np.concatenate(means),
        "instance_unwhitening": np.concatenate(unwh),
        "instance_whitening": np.concatenate(wh),
        "geometry": geometry,
        "source": np.array(["merged", ";".join(str(c["source"][0]) for c in caches)]),
        "label_names": np.array(names),
    }


def main(argv: list[str] | None = None) -> int:
    """Command-line entry point."""
    args, rest = _parser().parse_known_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for d in args.data:
        if not (Path(d) / "dataset.json").is_file():
            print(f"gucr_train.pretrain: error: {d} is not a dataset folder (no dataset.json)", file=sys.stderr)
            return 2
    if args.minutes <= 0:
        print(f"gucr_train.pretrain: error: --minutes {args.minutes}: must be positive", file=sys.stderr)
        return 2
    checkpoint = out / "checkpoint.pt"
    if args.resume and not checkpoint.is_file():
        print(f"gucr_train.pretrain: error: --resume but {checkpoint} does not exist: run without --resume", file=sys.stderr)
        return 2
    if checkpoint.is_file() and not args.resume:
        print(f"gucr_train.pretrain: error: {checkpoint} exists: pass --resume to continue it, or another --out", file=sys.stderr)
        return 2

    from .config import parse_args  # noqa: PLC0415
    from .data import DataError, _gucr, build_cache, load_cache, read_map_stats  # noqa: PLC0415

    probe = parse_args(rest)
    geometry = (probe.input_width, probe.input_height, probe.output_stride)
    merged_path = out / "merged.npz"
    try:
        if not merged_path.is_file():
            caches, names = [], []
            for k, d in enumerate(args.data):
                stats = out / f"stats-{k}.gmap"
                if not stats.is_file():
                    print(f"[pretrain] whitening statistics of {d} -> {stats}", file=sys.stderr)
                    _gucr().Map.build(str(d), str(stats), no_points=True, overwrite=True)
                cache = out / f"cache-{k}.npz"
                if not cache.is_file():
                    build_cache(d, stats, cache, *geometry, progress=not probe.quiet)
                caches.append(load_cache(cache, *geometry))
                names.append(read_map_stats(stats).label_names)
            merged = merge_caches(caches, names)
            tmp = merged_path.with_suffix(".tmp.npz")
            np.savez(tmp, **merged)
            tmp.replace(merged_path)
            del caches, merged
    except (DataError, PretrainError) as e:
        print(f"gucr_train.pretrain: error: {e}", file=sys.stderr)
        return 1
    trainer_argv = [
        "--data", str(args.data[0]), "--map", str(out / "stats-0.gmap"), "--cache", str(merged_path), "--out", str(out),
        "--time-budget-s", str(args.minutes * 60.0), "--threads", "0", "--calibrate-percentile", "0",
    ]
    if args.resume:
        trainer_argv += ["--resume", str(checkpoint)]
    config = parse_args(trainer_argv + rest)
    record = {
        "command": "python -m gucr_train.pretrain " + " ".join(argv if argv is not None else sys.argv[1:]),
        "datasets": [str(Path(d).resolve()) for d in args.data],
        "started": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "config": config.to_dict(),
    }
    (out / "pretrain.json").write_text(json.dumps(record, indent=2) + "\n")
    from .train import train  # noqa: PLC0415

    result = train(config)
    final = result["history"][-1] if result["history"] else {}
    print(json.dumps({"checkpoint": str(result["checkpoint"]), "final": final}))
    return 0


if __name__ == "__main__":
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    sys.exit(main())
