"""Calibrates a map's RANSAC inlier threshold to its network.

The paper's 0.22 degree threshold suits a network whose scene coordinates
are centimetres off at full resolution. A network that predicts at 1/4 of a
256x128 input (5.6 degrees per output pixel) and is metres off on many
pixels has almost no inliers under it: most queries then fail for lack of
them, and those that pass rest on a handful of lucky pixels. This module
runs the map's network (through ``gucr.Localiser``, so exactly what
``gucr localise`` runs) on frames with known poses, measures each kept
pixel's angular error (the angle between its bearing and its predicted
scene coordinate seen from the true pose), and writes a percentile of those
errors into the map's RANSAC defaults (``gucr.Map.set_ransac``), where
``gucr localise`` and ``gucr.Localiser`` find it. ``--threshold-deg`` on the
command line still overrides it per run.

    python -m gucr_train.calibrate MAP --data DATASET [--holdout-every 25] [--percentile 75] [--out NEW.gmap]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from .data import DataError, _gucr, holdout_mask

#: The threshold is kept in this range (degrees): the paper's value at the
#: bottom, and a cap beyond which RANSAC no longer separates anything.
MIN_THRESHOLD_DEG = 0.22
MAX_THRESHOLD_DEG = 20.0


def holdout_frames(n: int, every: int) -> np.ndarray:
    """The frames the trainer holds out (:func:`gucr_train.data.holdout_mask`); all frames when it holds out none."""
    held = holdout_mask(n, every)
    return np.flatnonzero(held) if held.any() else np.arange(n)


def angular_errors(map_path: str | Path, dataset: str | Path, frames: np.ndarray | None = None) -> np.ndarray:
    """Angular errors (degrees) of every kept pixel of the map's network on ``frames`` of ``dataset``."""
    gucr = _gucr()
    localiser = gucr.Localiser(str(map_path))
    ds = gucr.Dataset(str(dataset))
    frames = np.arange(len(ds)) if frames is None else frames
    errors = []
    for i in frames:
        result = localiser.localise(ds.load_rgb(int(i)))
        scene = result.scene_coordinates
        keep = np.isfinite(scene).all(axis=-1)
        if not keep.any():
            continue
        bearings = result.output_camera.bearing_image()[keep]
        seen = ds.camera_from_world(int(i)).transform(scene[keep].astype(np.float64))
        norm = np.linalg.norm(seen, axis=1)
        ok = norm > 1e-9
        cos = (seen[ok] * bearings[ok]).sum(axis=1) / norm[ok]
        errors.append(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))
    if not errors:
        raise DataError(
            f"the network of {map_path} keeps no pixel on the {len(frames)} calibration frames of {dataset}: "
            "it predicts no instance anywhere; train it longer before calibrating"
        )
    return np.concatenate(errors)


def calibrate(
    map_path: str | Path,
    dataset: str | Path,
    out: str | Path | None = None,
    holdout_every: int = 25,
    percentile: float = 75.0,
) -> dict:
    """Sets the RANSAC threshold of ``map_path`` (or of its copy ``out``) from the held-out angular errors.

    Returns the figures (frames, pixels, percentiles of the error, the threshold).
    """
    gucr = _gucr()
    if not 0.0 < percentile <= 100.0:
        raise ValueError(f"percentile {percentile}: must be in (0, 100]")
    m = gucr.Map.open(str(map_path))
    if not m.has_network:
        raise DataError(f"{map_path} has no network to calibrate: add one with gucr map add-network first")
    if (m.network_contract or {}).get("output_layout") == "pose_nc":
        raise DataError(f"the network of {map_path} predicts the pose directly (pose_nc): it runs no RANSAC to calibrate")
    n = len(gucr.Dataset(str(dataset)))
    frames = holdout_frames(n, holdout_every)
    errors = angular_errors(map_path, dataset, frames)
    raw = float(np.percentile(errors, percentile))
    threshold = float(np.clip(raw, MIN_THRESHOLD_DEG, MAX_THRESHOLD_DEG))
    report = {
        "map": str(out or map_path),
        "dataset": str(dataset),
        "frames": int(len(frames)),
        "pixels": int(errors.size),
        "error_percentiles_deg": {str(p): round(float(np.percentile(errors, p)), 3) for p in (10, 25, 50, 75, 90)},
        "percentile": percentile,
        "threshold_deg": round(threshold, 3),
    }
    target = Path(out) if out else Path(map_path)
    tmp = target.with_name(target.name + ".calibrating")
    note = {"set_by": "gucr_train.calibrate", **{k: v for k, v in report.items() if k != "map"}}
    gucr.Map.set_ransac(str(map_path), str(tmp), {"threshold_deg": report["threshold_deg"]}, overwrite=True, note=note)
    tmp.replace(target)
    return report


def main(argv: list[str] | None = None) -> int:
    """Command-line entry point."""
    p = argparse.ArgumentParser(prog="python -m gucr_train.calibrate", description=__doc__.split("\n\n")[0])
    p.add_argument("map", help="the map with the network (.gmap)")
    p.add_argument("--data", required=True, help="dataset folder with poses (the training database)")
    p.add_argument("--holdout-every", type=int, default=25, help="use the frames the trainer held out (0: all frames)")
    p.add_argument("--percentile", type=float, default=75.0, help="percentile of the angular errors that becomes the threshold")
    p.add_argument("--out", default="", help="write a calibrated copy here instead of rewriting MAP")
    a = p.parse_args(argv)
    gucr = _gucr()
    try:
        report = calibrate(a.map, a.data, a.out or None, a.holdout_every, a.percentile)
    except (DataError, ValueError, OSError, gucr.GucrError) as e:
        print(f"gucr_train.calibrate: error: {e}", file=sys.stderr)
        return 1
    print(json.dumps(report))
    return 0


if __name__ == "__main__":
    sys.exit(main())
