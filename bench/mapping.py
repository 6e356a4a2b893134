#!/usr/bin/env python3
"""The mapping recipe on a city nobody tuned on: the pixel and pose targets, and the curve against minutes.

For a seed (default 23; the recipe was developed on seeds 7 and 11), this

1. makes the ``small`` city (``gucr synth --preset small``: 1,146 database
   panoramas, the query sets ``track``, ``missing``, ``othercam`` and ``yaw``,
   the track poses turned to a random heading) unless it is there;
2. maps it with ``python -m gucr_train.map`` for each budget of ``--minutes``
   (default ``30``; the issue's curve is ``5,10,20,30,60``), on every core;
3. localises every query set with the map (``gucr localise --gt``), with the
   map's default pose pipeline and, when ``gucr localise`` has ``--refine``,
   also with ``--refine none``;
4. prints one table and writes ``bench/results/mapping-<date>.{md,json}``
   (the machine, its load, the commands).

Targets (issue 11, the 30-minute step on 2 cores, ``track``): >= 30% of
pixels within 0.5 m; median <= 0.3 m and <= 1.0 deg with >= 99% of the
queries localised.

    .venv/bin/python bench/mapping.py [--seed 23] [--minutes 5,10,20,30,60] [--work out/bench-mapping]
    .venv/bin/python bench/mapping.py --maps M1.gmap,M2.gmap --seed 23   # localise existing maps only

``make bench-mapping`` runs it (``BENCH_MAPPING_ARGS`` passes flags).
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import platform
import shutil
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
SETS = ("track", "missing", "othercam", "yaw")
TARGET_PCT_05 = 30.0
TARGET_MEDIAN_M = 0.3
TARGET_MEDIAN_DEG = 1.0
TARGET_LOCALISED = 0.99


def find_gucr(explicit: str) -> Path:
    for c in (explicit, os.environ.get("GUCR_BIN", ""), str(REPO / "target/release/gucr")):
        if c and Path(c).is_file():
            return Path(c)
    sys.exit("bench/mapping.py: no gucr binary: cargo build --release -p gucr-cli (or --gucr PATH)")


def run(cmd: list[str], log: Path | None = None, env: dict | None = None) -> subprocess.CompletedProcess:
    print("$ " + " ".join(cmd), flush=True)
    if log is None:
        return subprocess.run(cmd, check=False, env=env)
    with log.open("w") as f:
        return subprocess.run(cmd, check=False, stdout=f, stderr=subprocess.STDOUT, env=env)


def has_refine(gucr: Path) -> bool:
    out = subprocess.run([str(gucr), "localise", "--help"], capture_output=True, text=True, check=False).stdout
    return "--refine" in out


def localise(gucr: Path, gmap: Path, city: Path, out: Path, extra: list[str]) -> dict:
    """Runs every query set; returns {set: metrics + timing}."""
    rows = {}
    for name in SETS:
        q = city / "queries" / name
        if not (q / "dataset.json").is_file():
            continue
        o = out / name
        if o.exists():
            shutil.rmtree(o)  # a fresh run (this benchmark's own folder)
        out.mkdir(parents=True, exist_ok=True)
        t0 = time.time()
        proc = run([str(gucr), "localise", "--map", str(gmap), str(q), "--out", str(o), "--gt", str(q), "--quiet", *extra],
                   log=out.parent / f"{out.name}-{name}.log")
        if proc.returncode not in (0, 3) or not (o / "metrics.json").is_file():
            rows[name] = {"error": f"gucr localise exited {proc.returncode}: see {out.parent / f'{out.name}-{name}.log'}"}
            continue
        m = json.loads((o / "metrics.json").read_text())
        m["wall_s"] = time.time() - t0
        rows[name] = m
    return rows


def flatten(m: dict) -> dict:
    """The figures of one metrics.json that the table prints."""
    sc = pose = m  # metrics.json is flat (gucr_core::metrics)
    n = pose.get("n_queries", 0)
    failed = pose.get("n_failed", 0)
    return {
        "pct_within_0_5m": sc.get("pct_within_0_5m"),
        "pct_within_1m": sc.get("pct_within_1m"),
        "pct_within_3m": sc.get("pct_within_3m"),
        "median_m": pose.get("median_position_error_m"),
        "median_deg": pose.get("median_rotation_error_deg"),
        "p95_m": pose.get("p95_position_error_m"),
        "p95_deg": pose.get("p95_rotation_error_deg"),
        "localised": (n - failed) / n if n else None,
        "n_queries": n,
    }


def fmt(v, spec: str) -> str:
    return "-" if v is None else format(v, spec)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    ap.add_argument("--seed", type=int, default=23, help="city seed (the recipe was developed on 7 and 11)")
    ap.add_argument("--preset", default="small")
    ap.add_argument("--minutes", default="30", help="comma-separated training budgets")
    ap.add_argument("--work", default="out/bench-mapping", help="cities, maps and results")
    ap.add_argument("--maps", default="", help="comma-separated existing maps to localise instead of training")
    ap.add_argument("--gucr", default="")
    ap.add_argument("--python", default=sys.executable)
    ap.add_argument("--trainer-args", default="", help="extra trainer options, one string")
    ap.add_argument("--no-save", action="store_true")
    args = ap.parse_args(argv)

    gucr = find_gucr(args.gucr)
    work = Path(args.work)
    city = work / f"city{args.seed}"
    if not (city / "queries" / "yaw" / "dataset.json").is_file():
        if run([str(gucr), "synth", "--preset", args.preset, "--seed", str(args.seed), "--out", str(city), "--overwrite", "--quiet"]).returncode:
            return 1
    maps: list[tuple[str, Path, dict]] = []
    if args.maps:
        maps = [(Path(p).stem, Path(p), {}) for p in args.maps.split(",")]
    else:
        env = dict(os.environ, PYTHONPATH=str(REPO / "train"))
        for minutes in [float(m) for m in args.minutes.split(",")]:
            gmap = work / f"seed{args.seed}-{minutes:g}min.gmap"
            t0 = time.time()
            cmd = [args.python, "-m", "gucr_train.map", str(city / "database"), str(gmap), "--minutes", str(minutes),
                   "--overwrite", "--quiet", *args.trainer_args.split()]
            proc = run(cmd, log=work / f"seed{args.seed}-{minutes:g}min.train.log", env=env)
            if proc.returncode:
                print(f"mapping failed: see {work / f'seed{args.seed}-{minutes:g}min.train.log'}", file=sys.stderr)
                return 1
            lines = (work / f"seed{args.seed}-{minutes:g}min.train.log").read_text().strip().splitlines()
            report = json.loads(lines[-1])
            report["wall_s"] = time.time() - t0
            maps.append((f"{minutes:g} min", gmap, report))

    refine = has_refine(gucr)
    variants = [("default", [])] + ([("--refine none", ["--refine", "none"])] if refine else [])
    results = []
    for label, gmap, report in maps:
        for vname, extra in variants:
            rows = localise(gucr, gmap, city, work / f"{gmap.stem}-{'norefine' if extra else 'loc'}", extra)
            results.append({"map": str(gmap), "label": label, "variant": vname, "train": report, "sets": rows})

    lines = [
        f"# Mapping benchmark, seed {args.seed} ({args.preset}), {dt.datetime.now():%Y-%m-%d %H:%M}",
        "",
        f"machine: {platform.node()} {os.cpu_count()} cores, load {os.getloadavg()[0]:.1f} at the end; gucr {gucr}",
        "",
        "| map | poses | set | steps | held-out 0.5 m | px 0.5 / 1 / 3 m (%) | median m / deg | p95 m / deg | localised |",
        "|---|---|---|---:|---:|---|---|---|---:|",
    ]
    verdict = []
    for r in results:
        final = (r["train"] or {}).get("final", {})
        for name, m in r["sets"].items():
            if "error" in m:
                lines.append(f"| {r['label']} | {r['variant']} | {name} | | | {m['error']} | | | |")
                continue
            f = flatten(m)
            lines.append(
                f"| {r['label']} | {r['variant']} | {name} | {fmt(final.get('step'), '.0f')} | "
                f"{fmt(final.get('holdout_pct_within_0_5m'), '.1f')} | "
                f"{fmt(f['pct_within_0_5m'], '.1f')} / {fmt(f['pct_within_1m'], '.1f')} / {fmt(f['pct_within_3m'], '.1f')} | "
                f"{fmt(f['median_m'], '.3f')} / {fmt(f['median_deg'], '.2f')} | {fmt(f['p95_m'], '.2f')} / {fmt(f['p95_deg'], '.2f')} | "
                f"{fmt(None if f['localised'] is None else 100 * f['localised'], '.1f')}% |"
            )
            if name == "track" and r["variant"] == "default" and r["label"].startswith("30"):
                ok_a = (f["pct_within_0_5m"] or 0) >= TARGET_PCT_05
                ok_b = (f["median_m"] or 1e9) <= TARGET_MEDIAN_M and (f["median_deg"] or 1e9) <= TARGET_MEDIAN_DEG and (f["localised"] or 0) >= TARGET_LOCALISED
                verdict.append(f"target A (>= {TARGET_PCT_05:g}% within 0.5 m): {'met' if ok_a else 'NOT met'} ({fmt(f['pct_within_0_5m'], '.1f')}%)")
                verdict.append(
                    f"target B (median <= {TARGET_MEDIAN_M} m and <= {TARGET_MEDIAN_DEG} deg, >= 99% localised): "
                    f"{'met' if ok_b else 'NOT met'} ({fmt(f['median_m'], '.3f')} m, {fmt(f['median_deg'], '.2f')} deg, "
                    f"{fmt(None if f['localised'] is None else 100 * f['localised'], '.1f')}%)"
                )
    text = "\n".join(lines + [""] + verdict) + "\n"
    print(text)
    if not args.no_save:
        out = REPO / "bench" / "results"
        out.mkdir(parents=True, exist_ok=True)
        stamp = dt.datetime.now().strftime("%Y-%m-%d_%H%M")
        (out / f"mapping-seed{args.seed}-{stamp}.md").write_text(text)
        (out / f"mapping-seed{args.seed}-{stamp}.json").write_text(json.dumps(results, indent=1, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
