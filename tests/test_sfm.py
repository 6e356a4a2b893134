"""`gucr sfm` (python -m gucr.sfm, COLMAP via pycolmap) through the real binary.

A tiny synthetic city's database panoramas (100 frames, 1024x512, 7.7 m
apart on a 773 m drive) go through `gucr sfm` and `gucr import`; the
recovered camera centres, after the least-squares similarity (Umeyama) onto
the true ones, are within CENTRE_TOLERANCE of the truth. The synthetic
facades have little texture (about 1,000 SIFT features per frame at
1024x512, 385 at 512x256, where COLMAP registered 4 of 150 frames), so the
run lowers the inlier thresholds (--min-inliers 12). Measured: 66 of 100
frames in the largest model at 0.39 px, aligned centres 0.42 m rms, 1.12 m
at most, over a 163 m extent; 522 s on 2 heavily loaded cores, so it is
marked `sfm` and runs in `make test-sfm`, not `make test`. The bad-input
test runs in `make test`."""

import json
import os
import struct
import sys
import zlib

import numpy as np
import pytest

from conftest import run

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
    run(gucr, "synth", "--preset", "tiny", "--seed", "7", "--width", "1024", "--database-frames", "100",
        "--query-frames", "0",
        "--out", root / "D", "--quiet")
    return root


@pytest.mark.sfm
def test_sfm_recovers_the_drive_and_gucr_import_reads_it(gucr, city):
    db = city / "D" / "database"
    # The bottom eighth of every frame is masked, as an ego vehicle would be.
    mask = city / "mask.png"
    write_grey_png(mask, 1024, 512, lambda row: 0 if row >= 448 else 255)
    out = city / "S"
    proc = run_sfm(gucr, db / "images", "--out", out, "--mask", mask, "--threads", "2", "--min-inliers", "12")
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
