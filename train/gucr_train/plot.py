"""``python -m gucr_train.plot log.csv out.png``: training curves from the CSV log.

Draws, per epoch, the training and held-out loss (left) and the held-out %
of pixels within 0.5 m and 1 m (right) with Pillow only (no matplotlib).
"""

from __future__ import annotations

import csv
import math
import sys
from pathlib import Path

from PIL import Image, ImageDraw

SERIES = [
    ("train_loss", "train loss", (31, 119, 180)),
    ("holdout_loss", "held-out loss", (255, 127, 14)),
    ("holdout_pct_within_0_5m", "% within 0.5 m", (44, 160, 44)),
    ("holdout_pct_within_1m", "% within 1 m", (214, 39, 40)),
]


def read_log(path: str | Path) -> list[dict[str, float]]:
    """Rows of the log as floats (empty or non-numeric cells become NaN)."""
    with Path(path).open(newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        raise ValueError(f"{path} has no rows: train at least one epoch")

    def num(v: str) -> float:
        try:
            return float(v)
        except (TypeError, ValueError):
            return math.nan

    return [{k: num(v) for k, v in r.items()} for r in rows]


def _panel(draw: ImageDraw.ImageDraw, box, rows, series, title: str) -> None:
    x0, y0, x1, y1 = box
    draw.rectangle(box, outline=(0, 0, 0))
    draw.text((x0 + 4, y0 - 14), title, fill=(0, 0, 0))
    xs = [r["epoch"] for r in rows]
    vals = [r[k] for k, _, _ in series for r in rows if math.isfinite(r.get(k, math.nan))]
    if not vals:
        return
    lo, hi = min(vals), max(vals)
    hi = hi if hi > lo else lo + 1
    xmin, xmax = min(xs), max(xs) if max(xs) > min(xs) else min(xs) + 1
    draw.text((x0 - 44, y0), f"{hi:.3g}", fill=(0, 0, 0))
    draw.text((x0 - 44, y1 - 10), f"{lo:.3g}", fill=(0, 0, 0))
    draw.text((x0, y1 + 4), f"epoch {xmin:g}", fill=(0, 0, 0))
    draw.text((x1 - 60, y1 + 4), f"epoch {xmax:g}", fill=(0, 0, 0))
    for i, (key, label, colour) in enumerate(series):
        pts = [
            (x0 + (x1 - x0) * (r["epoch"] - xmin) / (xmax - xmin), y1 - (y1 - y0) * (r[key] - lo) / (hi - lo))
            for r in rows
            if math.isfinite(r.get(key, math.nan))
        ]
        if len(pts) > 1:
            draw.line(pts, fill=colour, width=2)
        for p in pts:
            draw.ellipse((p[0] - 2, p[1] - 2, p[0] + 2, p[1] + 2), fill=colour)
        draw.text((x0 + 8, y0 + 6 + 14 * i), label, fill=colour)


def plot(log: str | Path, out: str | Path) -> Path:
    """Writes the PNG and returns its path."""
    rows = read_log(log)
    image = Image.new("RGB", (1000, 400), (255, 255, 255))
    draw = ImageDraw.Draw(image)
    _panel(draw, (60, 30, 480, 360), rows, SERIES[:2], "loss")
    _panel(draw, (560, 30, 980, 360), rows, SERIES[2:], "held-out accuracy (%)")
    out = Path(out)
    image.save(out)
    return out


def main(argv: list[str] | None = None) -> int:
    """Command-line entry point."""
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 2 or argv[0] in ("-h", "--help"):
        print("usage: python -m gucr_train.plot LOG.csv OUT.png", file=sys.stderr)
        return 0 if argv and argv[0] in ("-h", "--help") else 2
    try:
        print(plot(argv[0], argv[1]))
    except (OSError, ValueError) as e:
        print(f"gucr_train.plot: error: {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
