#!/usr/bin/env python3
"""Soak test of `gucr localise` (`make soak`; not part of `make test`).

A folder of QUERIES images, HOSTILE of them hostile (truncated, random bytes,
empty, extreme shapes, a FIFO, links to /dev/zero and to a non-image, a
folder named like an image, blank frames), is localised twice with the same
map: once straight through, and once killed with SIGKILL KILLS times at
random moments and resumed with `--resume` after each kill. It checks:

* every query has exactly one line in `poses.jsonl` (nothing lost, nothing
  duplicated), in both runs;
* every good query that the uninterrupted run localised is localised by the
  interrupted one with the same pose (to 1 mm and 0.01 degrees; the figures
  print the largest difference);
* every hostile file that cannot be decoded has a per-query error, and the
  batch went on past it;
* the peak resident memory of every run stays under --max-rss-mb.

Blank frames (all black, all white) decode; what gucr answers for them is
printed, not checked: the "not localised" verdict is still open (issue 13).

    python3 scripts/soak.py [--queries 1000] [--kills 3] [--max-rss-mb 400]
"""

from __future__ import annotations

import argparse
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import time
import zlib
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def png_bytes(width: int, height: int, grey: int) -> bytes:
    """A grey 8-bit PNG of any declared size, written by hand (no Pillow)."""

    def chunk(kind: bytes, body: bytes) -> bytes:
        crc = zlib.crc32(kind + body) & 0xFFFFFFFF
        return len(body).to_bytes(4, "big") + kind + body + crc.to_bytes(4, "big")

    rows = b"".join(b"\x00" + bytes([grey]) * width for _ in range(height))
    ihdr = width.to_bytes(4, "big") + height.to_bytes(4, "big") + bytes([8, 0, 0, 0, 0])
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(rows, 9)) + chunk(b"IEND", b"")


def header_only_png(width: int, height: int) -> bytes:
    """A PNG whose header declares width x height and whose data is one empty row."""

    def chunk(kind: bytes, body: bytes) -> bytes:
        crc = zlib.crc32(kind + body) & 0xFFFFFFFF
        return len(body).to_bytes(4, "big") + kind + body + crc.to_bytes(4, "big")

    ihdr = width.to_bytes(4, "big") + height.to_bytes(4, "big") + bytes([8, 2, 0, 0, 0])
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"\x00")) + chunk(b"IEND", b"")


# Hostile kinds: (name, undecodable: must get a per-query error).
HOSTILE_KINDS = [
    ("truncated", True),
    ("random-bytes", True),
    ("empty-file", True),
    ("tall-1x40000", True),
    ("huge-header", True),
    ("fifo", True),
    ("link-dev-zero", True),
    ("link-not-image", True),
    ("folder", True),
    ("blank-black", False),
    ("blank-white", False),
]


def make_hostile(kind: str, path: Path, good: bytes, rng: random.Random, outside: Path) -> None:
    if kind == "truncated":
        path.write_bytes(good[: rng.randrange(8, len(good) // 2)])
    elif kind == "random-bytes":
        path.write_bytes(bytes(rng.randrange(256) for _ in range(rng.randrange(1, 4096))))
    elif kind == "empty-file":
        path.write_bytes(b"")
    elif kind == "tall-1x40000":
        path.write_bytes(png_bytes(1, 40_000, 0))
    elif kind == "huge-header":
        path.write_bytes(header_only_png(100_000, 50_000))
    elif kind == "fifo":
        os.mkfifo(path)
    elif kind == "link-dev-zero":
        path.symlink_to("/dev/zero")
    elif kind == "link-not-image":
        path.symlink_to(outside)
    elif kind == "folder":
        path.mkdir()
    elif kind == "blank-black":
        path.write_bytes(png_bytes(512, 256, 0))
    elif kind == "blank-white":
        path.write_bytes(png_bytes(512, 256, 255))
    else:
        raise ValueError(kind)


def run_gucr(cmd: list[str], kill_after: float | None) -> tuple[int | None, int, float]:
    """Runs cmd; with kill_after, SIGKILLs it then. Returns (exit code or None
    when killed, peak RSS in kB, seconds)."""
    start = time.monotonic()
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    if kill_after is not None:
        try:
            proc.wait(timeout=kill_after)
        except subprocess.TimeoutExpired:
            proc.send_signal(signal.SIGKILL)
    _, status, usage = os.wait4(proc.pid, 0)
    proc.returncode = os.waitstatus_to_exitcode(status)
    err = proc.stderr.read().decode(errors="replace") if proc.stderr else ""
    code = proc.returncode
    if code not in (0, 3, -9):
        sys.exit(f"soak: {' '.join(cmd)} exited {code}:\n{err}")
    return (None if code == -9 else code), usage.ru_maxrss, time.monotonic() - start


def records(folder: Path) -> dict[str, list[dict]]:
    out: dict[str, list[dict]] = {}
    for line in (folder / "poses.jsonl").read_text().splitlines():
        if line.strip():
            r = json.loads(line)
            out.setdefault(r["name"], []).append(r)
    return out


def pose_difference(a: dict, b: dict) -> tuple[float, float]:
    """Centre distance (m) and rotation angle between the poses (deg)."""
    import math

    dc = math.dist(a["camera_centre"], b["camera_centre"])
    qa = a["camera_from_world"]["quaternion_wxyz"]
    qb = b["camera_from_world"]["quaternion_wxyz"]
    dot = min(1.0, abs(sum(x * y for x, y in zip(qa, qb))))
    return dc, math.degrees(2 * math.acos(dot))


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--gucr", default=str(ROOT / "target/release/gucr"))
    p.add_argument("--map", default=str(ROOT / "maps/default.gmap"))
    p.add_argument("--work", default=str(ROOT / "out/soak"))
    p.add_argument("--queries", type=int, default=1000)
    p.add_argument("--hostile", type=float, default=0.1, help="fraction of hostile files")
    p.add_argument("--kills", type=int, default=3)
    p.add_argument("--max-rss-mb", type=float, default=400.0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--city", help="a gucr synth output whose query images to use (default: render one)")
    args = p.parse_args()
    rng = random.Random(args.seed)
    work = Path(args.work)
    n_hostile = round(args.queries * args.hostile)
    n_good = args.queries - n_hostile
    city = Path(args.city) if args.city else work / "city"
    sets = ("track", "missing", "othercam", "yaw")
    images = sorted(p for s in sets for p in (city / "queries" / s / "images").glob("*.png"))
    if len(images) < n_good:
        if args.city:
            sys.exit(f"soak: {city} has {len(images)} query images, {n_good} needed")
        shutil.rmtree(city, ignore_errors=True)
        per_set = -(-n_good // len(sets))
        print(f"soak: rendering {per_set} panoramas per query set of the demo city (seed 7)", flush=True)
        subprocess.run(
            [args.gucr, "synth", "--preset", "small", "--seed", "7", "--out", str(city),
             "--database-frames", "4", "--query-frames", str(per_set), "--quiet"],
            check=True,
        )
        images = sorted(p for s in sets for p in (city / "queries" / s / "images").glob("*.png"))
    images = images[:n_good]
    queries = work / "queries"
    shutil.rmtree(queries, ignore_errors=True)
    queries.mkdir(parents=True)
    outside = work / "not-an-image.txt"
    outside.write_text("a file outside the query folder\n")
    names = [f"q{i:04d}" for i in range(args.queries)]
    rng.shuffle(names)
    hostile: dict[str, str] = {}
    for i, name in enumerate(names[:n_hostile]):
        kind = HOSTILE_KINDS[i % len(HOSTILE_KINDS)][0]
        make_hostile(kind, queries / f"{name}.png", images[0].read_bytes(), rng, outside)
        hostile[name] = kind
    for name, image in zip(names[n_hostile:], images):
        os.link(image, queries / f"{name}.png")
    base = [args.gucr, "localise", "--map", args.map, str(queries), "--quiet"]

    straight = work / "straight"
    shutil.rmtree(straight, ignore_errors=True)
    code, rss_straight, seconds = run_gucr(base + ["--out", str(straight)], None)
    print(f"soak: uninterrupted run: exit {code}, {seconds:.1f} s, peak RSS {rss_straight / 1024:.0f} MB", flush=True)

    killed = work / "killed"
    shutil.rmtree(killed, ignore_errors=True)
    peak = rss_straight
    kills = 0
    for k in range(args.kills + 1):
        cmd = base + ["--out", str(killed)] + (["--resume"] if k > 0 else [])
        kill_after = rng.uniform(0.15, 0.6) * seconds if k < args.kills else None
        code, rss, t = run_gucr(cmd, kill_after)
        peak = max(peak, rss)
        if code is None:
            kills += 1
            done = len((killed / "poses.jsonl").read_text().splitlines()) if (killed / "poses.jsonl").exists() else 0
            print(f"soak: run {k + 1} killed (SIGKILL) after {t:.1f} s with {done} lines written", flush=True)
        else:
            print(f"soak: run {k + 1} finished: exit {code}, {t:.1f} s", flush=True)
            if k < args.kills:
                print("soak: (it finished before its kill: the batch is shorter than the kill time)")

    a, b = records(straight), records(killed)
    problems = []
    for folder, recs in (("uninterrupted", a), ("interrupted", b)):
        missing = [n for n in names if n not in recs]
        dup = [n for n, r in recs.items() if len(r) != 1]
        if missing or dup:
            problems.append(f"{folder}: {len(missing)} queries without a line, {len(dup)} with several")
    worst_m = worst_deg = 0.0
    good_ok = same = 0
    for name in names[n_hostile:]:
        ra, rb = a.get(name, [None])[0], b.get(name, [None])[0]
        if ra is None or rb is None:
            continue
        if ra["status"] == "ok":
            good_ok += 1
            if rb["status"] != "ok":
                problems.append(f"{name}: localised straight through, {rb['status']} after the kills")
                continue
            dm, ddeg = pose_difference(ra, rb)
            worst_m, worst_deg = max(worst_m, dm), max(worst_deg, ddeg)
            if dm <= 1e-3 and ddeg <= 0.01:
                same += 1
            else:
                problems.append(f"{name}: pose differs by {dm:.4f} m / {ddeg:.4f} deg")
    per_kind: dict[str, dict[str, int]] = {}
    for name, kind in hostile.items():
        r = b.get(name, [{}])[0]
        status = r.get("status", "missing")
        per_kind.setdefault(kind, {}).setdefault(status, 0)
        per_kind[kind][status] += 1
        must_fail = dict(HOSTILE_KINDS)[kind]
        if must_fail and (status == "ok" or not r.get("reason")):
            problems.append(f"{name} ({kind}): {status} without a per-query error")
    print(f"soak: {args.queries} queries ({n_good} good, {n_hostile} hostile), {kills} SIGKILLs, resumed after each")
    print(f"soak: good queries localised straight through: {good_ok}; the same pose after the kills: {same} "
          f"(largest difference {worst_m * 1000:.3f} mm, {worst_deg:.5f} deg)")
    for kind, counts in sorted(per_kind.items()):
        print(f"soak:   hostile {kind:<15} {counts}")
    print(f"soak: peak RSS {peak / 1024:.0f} MB (bound {args.max_rss_mb:.0f} MB)")
    if peak / 1024 > args.max_rss_mb:
        problems.append(f"peak RSS {peak / 1024:.0f} MB over the bound")
    lost = sum(1 for n in names if n not in b)
    print(f"soak: lost {lost}, duplicated {sum(1 for r in b.values() if len(r) > 1)}")
    for line in problems[:30]:
        print(f"soak: PROBLEM {line}")
    print("soak: passed" if not problems else f"soak: FAILED ({len(problems)} problems)")
    return 0 if not problems else 1


if __name__ == "__main__":
    sys.exit(main())
