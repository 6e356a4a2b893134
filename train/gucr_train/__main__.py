"""``python -m gucr_train [OPTIONS]``: train, then (with ``--export-map``) export into a map."""

from __future__ import annotations

import json
import sys

from .config import parse_args


def main(argv: list[str] | None = None) -> int:
    """Command-line entry point."""
    config = parse_args(argv)
    # Imported after parsing so that --help needs no torch start-up.
    from .export import ExportError, contract_for, export_onnx, pack_map  # noqa: PLC0415
    from .train import train  # noqa: PLC0415

    result = train(config)
    if config.export_map and int(__import__("os").environ.get("RANK", 0)) == 0:
        from pathlib import Path  # noqa: PLC0415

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
            return 1
        report = {"map": str(out), "onnx": str(onnx_path), "onnx_max_abs_diff": diff}
        # A direct pose (PoseNet) runs no RANSAC: nothing to calibrate.
        if config.calibrate_percentile > 0 and config.loss != "posenet":
            from .calibrate import calibrate  # noqa: PLC0415

            report["calibration"] = calibrate(out, config.data, None, config.holdout_every, config.calibrate_percentile)
        print(json.dumps(report))
    if result["history"]:
        print(json.dumps({"final": result["history"][-1]}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
