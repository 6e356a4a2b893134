"""`gucr sfm` (python -m gucr.sfm, COLMAP via pycolmap) through the real binary,
and the whole own-data walkthrough (docs/own-data.md) after it.

A tiny synthetic city's database panoramas (200 frames, 1024x512, 3.9 m
apart on a 773 m drive) go through `gucr sfm` and `gucr import`; the
recovered camera centres, after the least-squares similarity (Umeyama) onto
the true ones, are within CENTRE_TOLERANCE of the truth. The synthetic
facades have little texture (about 1,000 SIFT features per frame at
1024x512, 385 at 512x256, where COLMAP registered 4 of 150 frames), so the
run lowers the inlier thresholds (--min-inliers 12). Measured: 200 of 200
frames at 0.43 px, 8,036 points, aligned centres 0.33 m rms, 1.23 m at most,
over a 166 m extent, in 154 s on 2 loaded cores (at 7.7 m spacing, 100
frames: 66 registered). The SfM and the walkthrough's training take
minutes, so they are marked `sfm` and run in `make test-sfm`, not `make
test`. The bad-input test runs in `make test`."""

import json
import os
import struct
import sys
import zlib

import numpy as np
import pytest

from conftest import ROOT, run

pytest.importorskip("pycolmap")

#: RMS of the aligned camera centres, as a fraction of the drive's extent
#: (measured 0.0026: docs/import.md, "gucr sfm").
CENTRE_TOLERANCE = 0.01
#: Fraction of the frames the largest model must hold (measured 0.66).
MIN_REGISTERED = 0.5


def sfm_env():
    env = dict(os.environ)
    env["GUCR_PYTHON"] = sys.executable
    return env


def run_sfm(gucr, *args, expect=0):
    import subprocess

    proc = subprocess.run([str(gucr), "sfm", *map(str, args)], capture_output=True, text=True, env=sfm_env())
    assert proc.returncode == expect, f"gucr sfm exited {proc.returncode}\n{proc.stdout}\n{proc.stderr}"
    return proc


def centres(dataset):
    frames = json.loads((dataset / "poses.json").read_text())["frames"]
    return {f["name"]: np.array(f["world_from_camera"]["translation"]) for f in frames}


def umeyama(src, dst):
    """Scale s, rotation R, translation t minimising |s R src + t - dst|^2."""
    mu_s, mu_d = src.mean(0), dst.mean(0)
    a, b = src - mu_s, dst - mu_d
    u, d, vt = np.linalg.svd(b.T @ a / len(src))
    e = np.eye(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        e[2, 2] = -1
    r = u @ e @ vt
    s = np.trace(np.diag(d) @ e) / a.var(0).sum()
    return s, r, mu_d - s * r @ mu_s


def write_grey_png(path, width, height, value_of_row):
    """An 8-bit greyscale PNG whose row r is value_of_row(r) (no PIL: see gucr.sfm)."""
    raw = b"".join(b"\x00" + bytes([value_of_row(row)]) * width for row in range(height))
    chunk = lambda kind, data: struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0))
                     + chunk(b"IDAT", zlib.compress(raw)) + chunk(b"IEND", b""))


@pytest.fixture(scope="module")
def small_city(gucr, tmp_path_factory):
    root = tmp_path_factory.mktemp("sfm_small")
    run(gucr, "synth", "--preset", "tiny", "--seed", "7", "--width", "512", "--database-frames", "4",
        "--query-frames", "0", "--out", root / "D", "--quiet")
    return root


@pytest.fixture(scope="module")
def city(gucr, tmp_path_factory):
    root = tmp_path_factory.mktemp("sfm")
    run(gucr, "synth", "--preset", "tiny", "--seed", "7", "--width", "1024", "--database-frames", "200",
        "--query-frames", "0",
        "--out", root / "D", "--quiet")
    return root


@pytest.fixture(scope="module")
def sfm_model(gucr, city):
    """`gucr sfm` of the city's database panoramas, the bottom eighth masked as an ego vehicle would be."""
    db = city / "D" / "database"
    mask = city / "mask.png"
    write_grey_png(mask, 1024, 512, lambda row: 0 if row >= 448 else 255)
    out = city / "S"
    proc = run_sfm(gucr, db / "images", "--out", out, "--mask", mask, "--threads", "2", "--min-inliers", "12")
    return out, mask, proc


@pytest.mark.sfm
def test_sfm_recovers_the_drive_and_gucr_import_reads_it(gucr, city, sfm_model):
    db = city / "D" / "database"
    out, _, proc = sfm_model
    assert "1/3 extracting SIFT features" in proc.stdout and "registered" in proc.stdout
    record = json.loads((out / "sfm.json").read_text())["result"]
    assert (out / "sparse" / "0" / "images.bin").is_file()

    imported = city / "I"
    run(gucr, "import", out, "--labels", db / "labels", "--label-table", db / "labels.json", "--out", imported)
    truth, found = centres(db), centres(imported)
    assert record["registered"] == len(found) >= MIN_REGISTERED * len(truth), record
    names = sorted(found)
    src = np.array([found[n] for n in names])
    dst = np.array([truth[n] for n in names])
    s, r, t = umeyama(src, dst)
    errors = np.linalg.norm((s * (r @ src.T)).T + t - dst, axis=1)
    extent = np.linalg.norm(dst.max(0) - dst.min(0))
    rms = float(np.sqrt((errors**2).mean()))
    print(f"sfm: {len(found)} of {len(truth)} registered, {record['mean_reprojection_error_px']:.2f} px; "
          f"aligned centres rms {rms:.3f} m, max {errors.max():.3f} m, extent {extent:.1f} m")
    assert rms <= CENTRE_TOLERANCE * extent, (rms, extent)


def test_sfm_refuses_bad_input_with_the_fix(gucr, small_city, tmp_path):
    db = small_city / "D" / "database"
    proc = run_sfm(gucr, tmp_path / "nope", "--out", tmp_path / "o", expect=1)
    assert "no such folder" in proc.stderr and "ffmpeg" in proc.stderr
    small = tmp_path / "small.png"
    write_grey_png(small, 64, 32, lambda row: 255)
    proc = run_sfm(gucr, db / "images", "--out", tmp_path / "o", "--mask", small, expect=1)
    assert "the mask is 64x32 but the frames are 512x256" in proc.stderr
    proc = run_sfm(gucr, db / "images", "--out", tmp_path / "o", "--camera", "equirectangular",
                   "--mask", tmp_path / "missing.png", expect=1)
    assert "mask not found" in proc.stderr
    # An existing folder that is not a gucr sfm output is never removed.
    (tmp_path / "keep").mkdir()
    proc = run_sfm(gucr, db / "images", "--out", tmp_path / "keep", "--overwrite", expect=1)
    assert "holds no sfm.json" in proc.stderr
    # Without pycolmap's Python, gucr says how to get it.
    import subprocess

    env = sfm_env()
    env["GUCR_PYTHON"] = "/nonexistent/python3"
    proc = subprocess.run([str(gucr), "sfm", str(db / "images"), "--out", str(tmp_path / "o")],
                          capture_output=True, text=True, env=env)
    assert proc.returncode == 1 and "gucr[sfm]" in proc.stderr, proc.stderr


#: CamVid's 11-class colours of the synthetic city's classes (gucr labels convert --palette camvid11);
#: CamVid has no bare ground: a segmentation network trained on it leaves that void (0, 0, 0).
CAMVID11 = {
    "sky": (128, 128, 128), "building": (128, 0, 0), "pole": (192, 192, 128), "road": (128, 64, 128),
    "sidewalk": (60, 40, 222), "tree": (128, 128, 0), "car": (64, 0, 128), "ground": (0, 0, 0),
}
#: The walkthrough's stated result: more than this share of the held-out frames localised
#: within WALKTHROUGH_M and WALKTHROUGH_DEG of their SfM poses (in metres after the camera-height
#: scaling). Measured 2026-12-17 in two runs (8 minutes of training beside another run on 2
#: cores): 35 and 34 of 50, medians 1.07 m / 1.86 deg and 1.56 m / 2.43 deg, all 50 localised,
#: from the 160-minute encoder; 45 of 50, median 0.76 m / 1.15 deg from the shipped 260-minute one. The SfM cloud of the untextured synthetic facades is sparse (5,104 building
#: points, 30 derived instances for 10 buildings; the automatic splat radius, 8 px, gives a
#: target to 51% of the instance pixels), so the network is coarser than on the synthetic
#: ground truth.
WALKTHROUGH_SHARE = 0.5
WALKTHROUGH_M = 3.0
WALKTHROUGH_DEG = 5.0
#: Minutes of `make map` training in the walkthrough.
WALKTHROUGH_MINUTES = "8"


def write_colour_labels(db, out, factor):
    """The city's labels as a segmentation network gives them: CamVid colours, classes only (no
    instance ids), at 1/factor of the frame size (nearest neighbour)."""
    from PIL import Image

    table = json.loads((db / "labels.json").read_text())["labels"]
    lut = np.zeros((max(label["id"] for label in table) + 1, 3), np.uint8)
    for label in table:
        lut[label["id"]] = CAMVID11[label["class"]]
    out.mkdir(parents=True)
    for path in sorted((db / "labels").glob("*.png")):
        ids = np.asarray(Image.open(path)).astype(np.int64)
        Image.fromarray(lut[ids[factor // 2 :: factor, factor // 2 :: factor]]).save(out / path.name)


@pytest.mark.sfm
def test_the_own_data_walkthrough_from_frames_to_localised_queries(gucr, city, sfm_model):
    """docs/own-data.md end to end: frames -> gucr sfm -> colour labels converted -> import with the
    ego mask and metric scale from the camera height -> derived instances -> every 4th frame held
    out -> eight minutes of make map's training -> gucr localise against the held-out frames."""
    import subprocess
    import time

    db = city / "D" / "database"
    model, mask, _ = sfm_model
    work = city / "walk"
    write_colour_labels(db, work / "seg", 4)

    times = {}
    t = time.time()
    run(gucr, "labels", "convert", work / "seg", "--palette", "camvid11", "--out", work / "labels")
    assert (work / "labels" / "labels.json").is_file()
    # The synthetic rig is 2.5 m above the road.
    run(gucr, "import", model, "--labels", work / "labels", "--label-table", work / "labels" / "labels.json",
        "--resize-labels", "--mask", mask, "--scale-from", "camera-height=2.5", "--out", work / "all", "--quiet")
    provenance = json.loads((work / "all" / "dataset.json").read_text())
    assert "camera-height" in json.dumps(provenance), provenance
    # Instances are derived before the split, so that the database and the
    # held-out frames share one label table.
    run(gucr, "instances", work / "all", "--out", work / "derived", "--quiet")
    table = json.loads((work / "derived" / "labels.json").read_text())["labels"]
    assert sum(1 for label in table if label["is_instance"]) >= 5, table
    run(gucr, "dataset", "split", work / "derived", "--queries", "every=4", "--out", work / "D", "--quiet")
    times["data"] = time.time() - t

    t = time.time()
    env = {**os.environ, "PYTHONPATH": str(ROOT / "train"), "GUCR_BIN": str(gucr)}
    proc = subprocess.run(
        [sys.executable, "-m", "gucr_train.map", str(work / "D" / "database"), str(work / "net.gmap"), "--minutes", WALKTHROUGH_MINUTES],
        capture_output=True, text=True, env=env, timeout=1200,
    )
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-4000:]
    times["map"] = time.time() - t

    queries = work / "D" / "queries"
    proc = subprocess.run([str(gucr), "localise", "--map", str(work / "net.gmap"), str(queries), "--out",
                           str(work / "results"), "--gt", str(queries), "--quiet"], capture_output=True, text=True)
    assert proc.returncode in (0, 3), proc.stderr  # 3: some frames not localised, reported per frame
    metrics = json.loads((work / "results" / "metrics.json").read_text())
    poses = [json.loads(line) for line in (work / "results" / "poses.jsonl").read_text().splitlines() if line]
    good = [p for p in poses if p.get("position_error_m") is not None
            and p["position_error_m"] <= WALKTHROUGH_M and p["rotation_error_deg"] <= WALKTHROUGH_DEG]
    print(f"walkthrough: {len(good)} of {len(poses)} held-out frames within {WALKTHROUGH_M} m / {WALKTHROUGH_DEG} deg; "
          f"median {metrics['median_position_error_m']:.2f} m / {metrics['median_rotation_error_deg']:.2f} deg; "
          f"data {times['data']:.0f} s, map {times['map']:.0f} s")
    assert len(poses) >= 25
    assert len(good) > WALKTHROUGH_SHARE * len(poses), metrics
