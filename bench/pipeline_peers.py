#!/usr/bin/env python3
"""Whole-pipeline benchmark: `gucr localise` against a straightforward Python
reference (onnxruntime + numpy unwhitening + PoseLib RANSAC), same map, same
network, same queries, in one run.

The data, all made here from a seed:

* a synthetic city (`gucr synth --preset tiny --width W`) and its map
  (`gucr map build`), whose instance statistics do the unwhitening;
* a network of the benchmark's realistic size: a small FCN (three 3x3 convs,
  two of stride 2, a 1x1 head; 512x256 input, output stride 4, the map's
  labels + 3 coordinates) with random weights, whose output is

      head = truth + EPS * fcn(image)

  where `truth` is the whitened ground truth (labels as confident logits,
  instance coordinates whitened with the map's statistics) of query 0 of
  the city's `track` set at the output grid. The FCN costs what a real
  network of its size costs; its random output, scaled by EPS, is an
  image-dependent error on the coordinates (and never flips a label), so
  every query has its own noisy predictions of one known pose;
* the queries: the `track` images (each one is seen through the network
  above, so each query's true pose is query 0's).

Both pipelines read the same PNG files, run the same ONNX model with
onnxruntime on all cores, and estimate the pose from the same predictions
with a 0.22 degree inlier threshold: gucr with its own engine; the reference
with PoseLib's generalized absolute pose on a six-face cube rig (PoseLib has
no spherical camera), at most 1000 iterations, adaptive stopping. The
printed table and `bench/results/pipeline_peers-<date>.json` give queries
per second, median and 95th-percentile position and rotation errors, and
gucr's per-stage medians with "everything but inference" as a percentage of
inference.

Usage::

    .venv/bin/python bench/pipeline_peers.py            # 300 queries at 512x256
    .venv/bin/python bench/pipeline_peers.py --quick    # smoke: 6 queries at 128x64, nothing saved

`make bench-pipeline` runs the first after building gucr in release mode.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import math
import os
import platform
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "bench"))
sys.path.insert(0, str(REPO / "crates" / "gucr-core" / "tests" / "fixtures"))

import pnp_peers as pp  # noqa: E402  (cube rig, conversions)

DEFAULT_GUCR = REPO / "target" / "release" / "gucr"
DEFAULT_RESULTS = REPO / "bench" / "results"
DEFAULT_WORK = REPO / "bench" / "data" / "pipeline"
THRESHOLD_DEG = 0.22
ITERATIONS = 1000
CONFIDENCE = 0.9999
EPS = 0.05
SEED = 7


def log(msg: str) -> None:
    print(msg, flush=True)


def run(cmd: list[Any], **kw) -> subprocess.CompletedProcess:
    proc = subprocess.run([str(c) for c in cmd], capture_output=True, text=True, **kw)
    if proc.returncode not in (0, 3):
        raise SystemExit(f"{' '.join(map(str, cmd))} failed ({proc.returncode}):\n{proc.stderr}")
    return proc


# ---------------------------------------------------------------------------
# Data
# ---------------------------------------------------------------------------


def equirect_bearings(width: int, height: int) -> np.ndarray:
    """Bearings at pixel centres, gucr's convention (x right, y down, z forward), [h*w, 3]."""
    col, row = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
    lon = (col / width - 0.5) * 2 * np.pi
    lat = (0.5 - row / height) * np.pi
    b = np.stack([np.cos(lat) * np.sin(lon), -np.sin(lat), np.cos(lat) * np.cos(lon)], axis=-1)
    return b.reshape(-1, 3)


def pose_matrix(p: dict) -> tuple[np.ndarray, np.ndarray]:
    return pp.quat_wxyz_to_matrix(p["quaternion_wxyz"]), np.asarray(p["translation"], dtype=np.float64)


def decode_depth(code: np.ndarray, enc: dict) -> np.ndarray:
    lo, hi = enc["min_m"], enc["max_m"]
    d = lo * (hi / lo) ** ((code.astype(np.float64) - 1.0) / 65534.0)
    return np.where(code == 0, np.nan, d)


def truth_head(query_dir: Path, gmap, out_w: int, out_h: int) -> tuple[np.ndarray, dict]:
    """The whitened truth of frame 0 of a dataset folder at the output grid."""
    import cv2

    info = json.loads((query_dir / "dataset.json").read_text())
    frame = json.loads((query_dir / "poses.json").read_text())["frames"][0]
    name = frame["name"]
    labels = cv2.imread(str(query_dir / "labels" / f"{name}.png"), cv2.IMREAD_UNCHANGED)
    depth = decode_depth(cv2.imread(str(query_dir / "depth" / f"{name}.png"), cv2.IMREAD_UNCHANGED),
                         info["depth_encoding"])
    th, tw = labels.shape
    rows = np.minimum((2 * np.arange(out_h) + 1) * th // (2 * out_h), th - 1)
    cols = np.minimum((2 * np.arange(out_w) + 1) * tw // (2 * out_w), tw - 1)
    lab = labels[np.ix_(rows, cols)].astype(np.int64)
    dep = depth[np.ix_(rows, cols)]
    full_b = equirect_bearings(tw, th).reshape(th, tw, 3)
    b = full_b[np.ix_(rows, cols)].reshape(-1, 3)
    r, t = pose_matrix(frame["camera_from_world"])
    world = (b * dep.reshape(-1, 1) - t) @ r  # x_w = R^T (x_c - t)
    num_labels = len(gmap.labels)
    head = np.zeros((1, num_labels + 3, out_h, out_w), dtype=np.float32)
    flat_lab = lab.reshape(-1)
    hw = out_w * out_h
    logits = head[0, :num_labels].reshape(num_labels, hw)
    logits[flat_lab, np.arange(hw)] = 8.0
    xyz = head[0, num_labels:].reshape(3, hw)
    inst = gmap.instances
    for k, label in enumerate(inst["label"]):
        sel = (flat_lab == label) & np.isfinite(world[:, 0])
        w = (world[sel] - inst["mean"][k]) @ inst["whitening"][k].T
        xyz[:, sel] = w.T.astype(np.float32)
    return head, {"name": name, "camera_from_world": frame["camera_from_world"]}


def bench_model(head: np.ndarray, width: int, height: int, eps: float, path: Path) -> None:
    """head = truth + eps * FCN(image) (see the module docs)."""
    import make_test_models as mtm
    from onnx import TensorProto, helper, numpy_helper

    rng = np.random.default_rng(0)
    channels = head.shape[1]
    layers = [(3, 32, 3, 2), (32, 64, 3, 2), (64, 64, 3, 1), (64, channels, 1, 1)]
    nodes, inits, x = [], [], "image"
    for k, (cin, cout, ksize, stride) in enumerate(layers):
        w = (rng.standard_normal((cout, cin, ksize, ksize)) / np.sqrt(cin * ksize * ksize)).astype(np.float32)
        inits += [numpy_helper.from_array(w, f"w{k}"), numpy_helper.from_array(np.zeros(cout, np.float32), f"b{k}")]
        y = "fcn" if k == len(layers) - 1 else f"c{k}"
        nodes.append(helper.make_node("Conv", [x, f"w{k}", f"b{k}"], [y], strides=[stride, stride],
                                      pads=[ksize // 2] * 4))
        if y != "fcn":
            nodes.append(helper.make_node("Relu", [y], [f"r{k}"]))
            y = f"r{k}"
        x = y
    nodes += [helper.make_node("Mul", ["fcn", "eps"], ["noise"]), helper.make_node("Add", ["truth", "noise"], ["head"])]
    inits += [numpy_helper.from_array(head, "truth"), numpy_helper.from_array(np.full((1,), eps, np.float32), "eps")]
    graph = helper.make_graph(
        nodes, "pipeline_bench",
        [helper.make_tensor_value_info("image", TensorProto.FLOAT, [1, 3, height, width])],
        [helper.make_tensor_value_info("head", TensorProto.FLOAT, list(head.shape))],
        initializer=inits,
    )
    mtm.save(helper.make_model(graph, opset_imports=[helper.make_opsetid("", mtm.OPSET)]), path)


def prepare(gucr: Path, work: Path, width: int, queries: int, eps: float) -> dict[str, Any]:
    """Makes (or reuses) the city, the map with the bench network and the query folder."""
    import make_test_models as mtm
    from gucr.gmap import read_gmap

    stamp = {"width": width, "queries": queries, "eps": eps, "seed": SEED, "version": 1}
    if (work / "stamp.json").is_file() and json.loads((work / "stamp.json").read_text()) == stamp:
        return json.loads((work / "setup.json").read_text())
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir(parents=True)
    d = work / "D"
    log(f"synthesising a tiny city at {width}x{width // 2} with {queries} queries per set ...")
    run([gucr, "synth", "--preset", "tiny", "--seed", SEED, "--width", width, "--query-frames", queries,
         "--out", d, "--quiet"])
    run([gucr, "map", "build", d / "database", "--out", work / "city.gmap"])
    gmap = read_gmap(work / "city.gmap")
    in_w, in_h = width, width // 2
    stride = 4
    head, truth = truth_head(d / "queries" / "track", gmap, in_w // stride, in_h // stride)
    bench_model(head, in_w, in_h, eps, work / "net.onnx")
    contract = mtm.contract(in_w, in_h, len(gmap.labels), stride)
    (work / "contract.json").write_text(json.dumps(contract, indent=1))
    run([gucr, "map", "add-network", work / "city.gmap", "--onnx", work / "net.onnx", "--contract",
         work / "contract.json", "--out", work / "net.gmap"])
    images = work / "queries"
    images.mkdir()
    for p in sorted((d / "queries" / "track" / "images").iterdir()):
        shutil.copy(p, images / p.name)
    setup = {"map": str(work / "net.gmap"), "queries": str(images), "truth": truth,
             "contract": contract, "onnx": str(work / "net.onnx")}
    (work / "setup.json").write_text(json.dumps(setup, indent=1))
    (work / "stamp.json").write_text(json.dumps(stamp))
    return setup


# ---------------------------------------------------------------------------
# The pipelines
# ---------------------------------------------------------------------------


def errors(r: np.ndarray, t: np.ndarray, truth: dict) -> tuple[float, float]:
    rt, tt = pose_matrix(truth)
    return (float(np.linalg.norm(pp.centre_of(r, t) - pp.centre_of(rt, tt))), pp.rotation_error_deg(r, rt))


def run_gucr(gucr: Path, setup: dict, out: Path, threads: int) -> dict[str, Any]:
    shutil.rmtree(out, ignore_errors=True)
    start = time.perf_counter()
    proc = run([gucr, "localise", "--map", setup["map"], setup["queries"], "--out", out, "--quiet",
                "--no-points", "--intra-threads", threads])
    wall = time.perf_counter() - start
    records = [json.loads(l) for l in (out / "poses.jsonl").read_text().splitlines()]
    metrics = json.loads((out / "metrics.json").read_text())
    errs = []
    for r in records:
        if r["status"] == "ok":
            errs.append(errors(*pose_matrix(r["camera_from_world"]), setup["truth"]["camera_from_world"]))
        else:
            errs.append((math.inf, math.inf))
    stages = metrics.get("median_stage_ms", {})
    return {"wall_s": wall, "queries_per_s_internal": metrics.get("queries_per_s"), "errors": errs,
            "median_stage_ms": stages, "non_inference_pct_of_inference": metrics.get("non_inference_pct_of_inference"),
            "summary_stdout": proc.stdout}


def run_reference(setup: dict, threads: int) -> dict[str, Any]:
    """The straightforward pipeline: one query after another."""
    import cv2
    import onnxruntime as ort
    import poselib
    from gucr.gmap import read_gmap

    c = setup["contract"]
    gmap = read_gmap(setup["map"])
    inst = gmap.instances
    by_label = {int(l): k for k, l in enumerate(inst["label"])}
    so = ort.SessionOptions()
    so.intra_op_num_threads = threads
    sess = ort.InferenceSession(setup["onnx"], so, providers=["CPUExecutionProvider"])
    num_labels = c["num_labels"]
    ow, oh = c["input_width"] // c["output_stride"], c["input_height"] // c["output_stride"]
    bearings = equirect_bearings(ow, oh)
    mean, std = np.array(c["mean"], np.float32), np.array(c["std"], np.float32)
    rotations = pp.cube_face_rotations()
    thr = pp.pinhole_threshold_px(THRESHOLD_DEG, pp.CUBE_FACE_F)
    opt = {"max_reproj_error": thr, "max_iterations": ITERATIONS, "min_iterations": 0,
           "success_prob": CONFIDENCE, "seed": 0}
    errs, stage = [], {"decode": [], "inference": [], "unwhiten": [], "ransac": []}
    files = sorted(Path(setup["queries"]).iterdir())
    start = time.perf_counter()
    for f in files:
        t0 = time.perf_counter()
        bgr = cv2.imread(str(f), cv2.IMREAD_COLOR)
        rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        if rgb.shape[:2] != (c["input_height"], c["input_width"]):
            rgb = cv2.resize(rgb, (c["input_width"], c["input_height"]), interpolation=cv2.INTER_AREA)
        x = ((rgb.astype(np.float32) / 255.0 - mean) / std).transpose(2, 0, 1)[None]
        t1 = time.perf_counter()
        head = sess.run([c["output_name"]], {c["input_name"]: np.ascontiguousarray(x)})[0][0]
        t2 = time.perf_counter()
        labels = head[:num_labels].reshape(num_labels, -1).argmax(axis=0)
        coords = head[num_labels:].reshape(3, -1).T.astype(np.float64)
        keep = np.array([l in by_label for l in labels])
        idx = np.array([by_label[int(l)] for l in labels[keep]], dtype=np.int64)
        points = np.einsum("nij,nj->ni", inst["unwhitening"][idx], coords[keep]) + inst["mean"][idx]
        b = bearings[keep]
        t3 = time.perf_counter()
        face, face_pixels = pp.assign_cube_faces(b)
        present = [k for k in range(6) if len(face_pixels[k])]
        exts, cams = [], []
        for k in present:
            pose = poselib.CameraPose()
            pose.q = pp.matrix_to_quat_wxyz(rotations[k])
            pose.t = np.zeros(3)
            exts.append(pose)
            h = pp.CUBE_FACE_SIZE / 2
            cams.append(poselib.Camera("PINHOLE", [pp.CUBE_FACE_F, pp.CUBE_FACE_F, h, h],
                                       pp.CUBE_FACE_SIZE, pp.CUBE_FACE_SIZE))
        if len(points) >= 4:
            pose, _ = poselib.estimate_generalized_absolute_pose(
                [np.ascontiguousarray(face_pixels[k]) for k in present],
                [np.ascontiguousarray(points[face == k]) for k in present], exts, cams, opt, {})
            errs.append(errors(np.asarray(pose.R), np.asarray(pose.t), setup["truth"]["camera_from_world"]))
        else:
            errs.append((math.inf, math.inf))
        t4 = time.perf_counter()
        for k, v in zip(stage, [t1 - t0, t2 - t1, t3 - t2, t4 - t3]):
            stage[k].append(1e3 * v)
    wall = time.perf_counter() - start
    return {"wall_s": wall, "errors": errs,
            "median_stage_ms": {k: float(np.median(v)) for k, v in stage.items()}}


def summarise(name: str, res: dict, n: int) -> dict[str, Any]:
    pos = np.array([e[0] for e in res["errors"]])
    rot = np.array([e[1] for e in res["errors"]])
    return {"pipeline": name, "queries": n, "queries_per_s": n / res["wall_s"],
            "failed": int(np.sum(~np.isfinite(pos))),
            "median_position_error_m": float(np.median(pos)), "p95_position_error_m": float(np.percentile(pos, 95)),
            "median_rotation_error_deg": float(np.median(rot)), "p95_rotation_error_deg": float(np.percentile(rot, 95)),
            "median_stage_ms": res["median_stage_ms"]}


def main(argv: list[str] | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--gucr", type=Path, default=DEFAULT_GUCR)
    ap.add_argument("--width", type=int, default=512)
    # 300: gucr's run lasts ~3 s, so that filling and draining the pipeline
    # and ONNX Runtime's first call (a few per cent of a 60-query run) no
    # longer move the share of everything but inference.
    ap.add_argument("--queries", type=int, default=300)
    ap.add_argument("--eps", type=float, default=EPS)
    ap.add_argument("--threads", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--work", type=Path, default=DEFAULT_WORK)
    ap.add_argument("--results", type=Path, default=DEFAULT_RESULTS)
    ap.add_argument("--quick", action="store_true", help="6 queries at 128x64, nothing saved")
    ap.add_argument("--no-save", action="store_true")
    a = ap.parse_args(argv)
    if a.quick:
        a.width, a.queries, a.no_save = 128, 6, True
    if not a.gucr.is_file():
        raise SystemExit(f"{a.gucr} does not exist: cargo build --release -p gucr-cli (or pass --gucr)")
    setup = prepare(a.gucr, a.work, a.width, a.queries, a.eps)
    n = len(list(Path(setup["queries"]).iterdir()))
    log(f"{n} queries at {a.width}x{a.width // 2}, network output {setup['contract']['input_width'] // 4}x"
        f"{setup['contract']['input_height'] // 4}, {a.threads} threads")
    ref = summarise("python reference (onnxruntime + numpy + PoseLib)", run_reference(setup, a.threads), n)
    g_raw = run_gucr(a.gucr, setup, a.work / "gucr_out", a.threads)
    g = summarise("gucr localise", g_raw, n)
    # gucr's own rate covers the batch (as the reference's loop does), not
    # the process start, map check and session creation; both are kept.
    g["queries_per_s_with_startup"] = g["queries_per_s"]
    if g_raw["queries_per_s_internal"]:
        g["queries_per_s"] = g_raw["queries_per_s_internal"]
    g["non_inference_pct_of_inference"] = g_raw["non_inference_pct_of_inference"]
    rows = [ref, g]
    log("")
    log(f"{'pipeline':52} {'q/s':>7} {'failed':>6} {'med pos m':>10} {'p95 pos m':>10} {'med rot deg':>11} {'p95 rot deg':>11}")
    for r in rows:
        log(f"{r['pipeline']:52} {r['queries_per_s']:7.2f} {r['failed']:6d} {r['median_position_error_m']:10.4f} "
            f"{r['p95_position_error_m']:10.4f} {r['median_rotation_error_deg']:11.4f} {r['p95_rotation_error_deg']:11.4f}")
    log(f"gucr / reference throughput: {g['queries_per_s'] / ref['queries_per_s']:.2f}x "
        f"(gucr with process start-up: {g['queries_per_s_with_startup']:.2f} q/s)")
    for r in rows:
        log(f"  {r['pipeline']}: median ms per stage "
            + ", ".join(f"{k} {v:.2f}" for k, v in r["median_stage_ms"].items()))
    if g["non_inference_pct_of_inference"] is not None:
        log(f"  gucr: everything but inference adds {g['non_inference_pct_of_inference']:.1f}% to inference "
            "(wall time per query over median inference time, minus 1)")
    result = {"date": dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"),
              "machine": {"platform": platform.platform(), "cpus": os.cpu_count(), "processor": platform.processor(),
                          # Other work on the machine skews every figure: keep how busy it was.
                          "load_average_1_5_15_min": list(os.getloadavg())},
              "settings": {"width": a.width, "queries": n, "eps": a.eps, "threads": a.threads,
                           "threshold_deg": THRESHOLD_DEG, "reference_iterations_max": ITERATIONS,
                           "reference_confidence": CONFIDENCE},
              "rows": rows}
    if not a.no_save:
        a.results.mkdir(parents=True, exist_ok=True)
        path = a.results / f"pipeline_peers-{dt.date.today().isoformat()}.json"
        path.write_text(json.dumps(result, indent=1))
        log(f"wrote {path}")
    return result


if __name__ == "__main__":
    main()
