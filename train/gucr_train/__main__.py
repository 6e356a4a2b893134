"""``python -m gucr_train [OPTIONS]``: train, then (with ``--export-map``) export into a map.

``python -m gucr_train.map DATABASE OUT.gmap --minutes N`` does the whole
mapping step (statistics, training, export, calibration) in one command.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

from .config import TrainConfig, parse_args


def run(config: TrainConfig) -> dict | None:
    """Trains ``config`` and, with ``export_map``, exports and calibrates; returns the report (``None``: export failed)."""
    # Imported here so that --help needs no torch start-up.
    from .export import ExportError, contract_for, export_onnx, pack_map  # noqa: PLC0415
    from .train import train  # noqa: PLC0415

    result = train(config)
    report: dict = {}
    if result["history"]:
        report["final"] = result["history"][-1]
    if config.export_map and int(os.environ.get("RANK", 0)) == 0:
        out = Path(config.export_map)
        onnx_path = Path(config.out) / "model.onnx"
        try:
            diff = export_onnx(
                result["model"], result["config"], result["data"].num_labels, onnx_path,
                normalisation=result["data"].normalisation(),
            )
            pack_map(config.map, onnx_path, contract_for(result["config"], result["data"].num_labels), out)
        except ExportError as e:
            print(f"gucr_train: error: {e}", file=sys.stderr)
            return None
        report.update({"map": str(out), "onnx": str(onnx_path), "onnx_max_abs_diff": diff})
        # A direct pose (PoseNet) runs no RANSAC: nothing to calibrate.
        if config.calibrate_percentile > 0 and config.loss != "posenet":
            from .calibrate import calibrate  # noqa: PLC0415

            report["calibration"] = calibrate(out, config.data, None, config.holdout_every, config.calibrate_percentile)
    return report


def main(argv: list[str] | None = None) -> int:
    """Command-line entry point."""
    config = parse_args(argv)
    report = run(config)
    if report is None:
        return 1
    if "map" in report:
        print(json.dumps({k: v for k, v in report.items() if k != "final"}))
    if "final" in report:
        print(json.dumps({"final": report["final"]}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
