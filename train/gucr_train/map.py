"""Maps a city in one command: statistics, training for a time budget, export, calibration.

    python -m gucr_train.map DATABASE OUT.gmap [--minutes 30] [--work DIR] [--points] [TRAINER OPTIONS...]

is what ``make map DATA=DATABASE OUT=OUT.gmap MINUTES=30`` runs. For any dataset
folder (synthetic or imported with ``gucr import``):

1. the instance whitening statistics: ``gucr.Map.build`` of the dataset (no
   point cloud unless ``--points``, so the map stays a few MB);
2. training with the ``fast`` recipe (or ``--recipe``), started from the
   shipped one-time encoder (``--encoder``), for ``--minutes`` of wall
   time on every core, with a progress bar and the held-out curve (``log.csv``,
   ``log.png`` in the work folder); the learning-rate schedule follows the
   budget, and ``checkpoint.pt`` is written every epoch and every 10 minutes, so a stopped run
   continues with ``--resume`` (the same command with ``--resume`` added);
3. export to ONNX, checked against PyTorch, packed with the statistics into
   ``OUT.gmap``;
4. the map's RANSAC threshold calibrated to the network on held-out frames.

Every other option is the trainer's (``python -m gucr_train --help``) and wins
over the recipe. It prints one JSON line with the map, the training figures and
the calibration.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path


#: ACE's one-time step, shipped: ``gucr_train.pretrain`` on six synthetic cities
#: (seeds 7, 1001-1005); the file's ``pretrain`` key holds the commands.
SHIPPED_ENCODER = Path(__file__).resolve().parent / "encoders" / "fast-6cities.pt"


def _start_from(encoder: str, rest: list[str]) -> list[str]:
    """The ``--init-from`` the per-city run starts from (none when the trainer options already say)."""
    if any(a == "--init-from" or a.startswith("--init-from=") for a in rest) or encoder == "none":
        return []
    if encoder == "shipped":
        recipe = next((rest[i + 1] for i, a in enumerate(rest[:-1]) if a == "--recipe"), "fast")
        recipe = next((a.split("=", 1)[1] for a in rest if a.startswith("--recipe=")), recipe)
        if recipe != "fast":
            return []
        if not SHIPPED_ENCODER.is_file():
            raise FileNotFoundError(
                f"the shipped encoder {SHIPPED_ENCODER} is missing (a damaged install?): reinstall gucr-train, "
                "or pass --encoder CHECKPOINT or --encoder none"
            )
        return ["--init-from", str(SHIPPED_ENCODER)]
    if not Path(encoder).is_file():
        raise FileNotFoundError(f"--encoder {encoder} does not exist: pass a checkpoint.pt, 'shipped' or 'none'")
    return ["--init-from", encoder]


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m gucr_train.map",
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
        epilog="Any other option is passed to the trainer (python -m gucr_train --help).",
    )
    p.add_argument("data", help="the database dataset folder (gucr dataset layout)")
    p.add_argument("out", help="the map to write (.gmap: statistics + network + calibrated RANSAC threshold)")
    p.add_argument("--minutes", type=float, default=30.0, help="wall-clock training budget")
    p.add_argument("--work", default="", help="work folder: cache, checkpoints, log (default: OUT without .gmap + '.work')")
    p.add_argument(
        "--encoder",
        default="shipped",
        help="where the network starts: 'shipped' (the one-time encoder shipped with the trainer, "
             f"{SHIPPED_ENCODER.name}, for the fast recipe; a random start for other recipes), a checkpoint.pt "
             "(gucr_train.pretrain's or another run's), or 'none' (random); an explicit --init-from wins",
    )
    p.add_argument("--points", action="store_true", help="keep the dataset's point cloud in the map (larger file; the viewer shows it)")
    p.add_argument("--resume", action="store_true", help="continue the run in the work folder from its checkpoint")
    p.add_argument("--overwrite", action="store_true", help="replace OUT if it exists")
    return p


def main(argv: list[str] | None = None) -> int:
    """Command-line entry point."""
    args, rest = _parser().parse_known_args(argv)
    out = Path(args.out)
    if out.exists() and not args.overwrite and not args.resume:
        print(f"gucr_train.map: error: {out} exists: pass --overwrite to replace it", file=sys.stderr)
        return 2
    if not (Path(args.data) / "dataset.json").is_file():
        print(
            f"gucr_train.map: error: {args.data} is not a dataset folder (no dataset.json): make one with "
            "`gucr synth` or `gucr import`",
            file=sys.stderr,
        )
        return 2
    if args.minutes <= 0:
        print(f"gucr_train.map: error: --minutes {args.minutes}: must be positive", file=sys.stderr)
        return 2
    work = Path(args.work) if args.work else out.with_name(out.stem + ".work")
    work.mkdir(parents=True, exist_ok=True)
    stats = work / "stats.gmap"

    from .config import parse_args  # noqa: PLC0415
    from .data import DataError, _gucr  # noqa: PLC0415

    if not stats.is_file():
        print(f"[map] whitening statistics of {args.data} -> {stats}", file=sys.stderr)
        gucr = _gucr()
        try:
            gucr.Map.build(str(args.data), str(stats), no_points=not args.points, overwrite=True)
        except gucr.GucrError as e:
            print(f"gucr_train.map: error: {e}", file=sys.stderr)
            return 1
    trainer_argv = [
        "--data", str(args.data), "--map", str(stats), "--out", str(work), "--time-budget-s", str(args.minutes * 60.0),
        "--threads", "0", "--export-map", str(out),
    ]
    checkpoint = work / "checkpoint.pt"
    if args.resume:
        if not checkpoint.is_file():
            print(f"gucr_train.map: error: --resume but {checkpoint} does not exist: run without --resume", file=sys.stderr)
            return 2
        trainer_argv += ["--resume", str(checkpoint)]
    try:
        start = [] if args.resume else _start_from(args.encoder, rest)
    except FileNotFoundError as e:
        print(f"gucr_train.map: error: {e}", file=sys.stderr)
        return 2
    if start:
        print(f"[map] starting from the encoder {start[1]}", file=sys.stderr)
    config = parse_args(trainer_argv + start + rest)
    from .__main__ import run  # noqa: PLC0415

    try:
        report = run(config)
    except DataError as e:
        print(f"gucr_train.map: error: {e}", file=sys.stderr)
        return 1
    if report is None:
        return 1
    try:
        from .plot import plot  # noqa: PLC0415

        plot(work / "log.csv", work / "log.png")
        report["curve"] = str(work / "log.png")
    except Exception as e:  # noqa: BLE001 - the plot is a convenience; the map is written
        print(f"gucr_train.map: warning: no curve plotted ({e})", file=sys.stderr)
    report["work"] = str(work)
    print(json.dumps(report))
    return 0


if __name__ == "__main__":
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    sys.exit(main())
