#!/usr/bin/env python3
"""Side-by-side benchmark of gucr's absolute-pose engine against its peers.

One run generates (once, then reuses) synthetic correspondence sets with a
known ground-truth pose, solves every problem with

* gucr (``target/release/gucr pnp ... --repeat N``; the time is measured inside
  gucr around unprojection + RANSAC + refinement, file I/O excluded),
* OpenCV ``solvePnPRansac`` (EPNP, P3P, SQPNP and the USAC variants),
* PoseLib ``estimate_absolute_pose`` and, on full-sphere sets,
  ``estimate_generalized_absolute_pose`` on a six-camera cube rig,
* pycolmap ``estimate_and_refine_absolute_pose`` (PINHOLE and, on full-sphere
  sets, EQUIRECTANGULAR),

with the same inlier threshold (0.22 degrees, converted to each peer's units)
in a fixed-1000-iterations mode and an adaptive mode, and prints one table:
median time, median rotation and position error, and each method's time
relative to gucr. The table is also written as Markdown and JSON into
``bench/results/`` with the date and the machine.

Each peer library runs in its own worker process (this file with
``--worker``), so that a missing library or a crash inside a peer (pycolmap
segfaults on some bad inputs) is reported in the table instead of ending the
run.

Usage::

    .venv/bin/python bench/pnp_peers.py            # full run, several minutes
    .venv/bin/python bench/pnp_peers.py --quick    # CI smoke, a minute or two

``scripts/setup-python.sh`` installs the peers (requirements/bench.txt);
``cargo build --release -p gucr-cli`` builds gucr.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime as dt
import hashlib
import json
import math
import os
import platform
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Callable, Iterable

import numpy as np

REPO = Path(__file__).resolve().parent.parent
DEFAULT_DATA_DIR = REPO / "bench" / "data"
DEFAULT_RESULTS_DIR = REPO / "bench" / "results"
DEFAULT_GUCR = REPO / "target" / "release" / "gucr"

#: Bumped whenever the generator changes, so that stale data is regenerated.
GENERATOR_VERSION = 1

# --------------------------------------------------------------------------
# Problem definition
# --------------------------------------------------------------------------

#: The pinhole camera of the pinhole sets (gucr's continuous pixel
#: convention, which is also COLMAP's; OpenCV and PoseLib apply the same
#: formula x = fx X/Z + cx to these numbers, so all peers see one geometry).
PINHOLE = {"model": "pinhole", "width": 640, "height": 480,
           "fx": 500.0, "fy": 500.0, "cx": 320.0, "cy": 240.0}
#: Image noise of the pinhole sets, pixels (standard deviation per axis).
PIXEL_NOISE_PX = 0.5
#: Equivalent angular noise of the full-sphere sets (0.5 px at f = 500), rad.
ANGULAR_NOISE_RAD = PIXEL_NOISE_PX / PINHOLE["fx"]
#: The equirectangular panorama the full-sphere bearings are expressed in for
#: pycolmap (gucr, PoseLib's rig and the truth use the bearings themselves).
PANORAMA = {"model": "equirectangular", "width": 4096, "height": 2048}
#: Cube-face cameras of PoseLib's generalized rig: 90 degree field of view.
CUBE_FACE_F = 500.0
CUBE_FACE_SIZE = 1000
#: Depth range of the inlier points in the camera frame, metres.
DEPTH_RANGE_M = (2.0, 20.0)
#: Camera centres are drawn in this cube, metres.
CENTRE_RANGE_M = 5.0
OUTLIER_RATIO = 0.5
#: A peer's worker process (one problem, all its methods) is stopped after this long.
WORKER_TIMEOUT_S = 900
#: A solution counts as "found" within these errors of the truth.
FOUND_ROT_DEG = 1.0
FOUND_POS_M = 0.1


@dataclasses.dataclass(frozen=True)
class Settings:
    """The RANSAC settings shared by every method of a run."""

    threshold_deg: float = 0.22
    iterations: int = 1000
    confidence: float = 0.9999
    repeats: int = 5


@dataclasses.dataclass(frozen=True)
class SetSpec:
    """One correspondence set: a geometry, a size and several problems."""

    geometry: str  # "pinhole" or "sphere"
    size: int
    problems: int
    seed: int

    @property
    def name(self) -> str:
        return f"{self.geometry}-{self.size}"


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    """A uniformly distributed rotation matrix."""
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    return quat_wxyz_to_matrix(q)


def quat_wxyz_to_matrix(q: Iterable[float]) -> np.ndarray:
    """Rotation matrix of a unit quaternion (w, x, y, z)."""
    w, x, y, z = (float(v) for v in q)
    n = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / n, x / n, y / n, z / n
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def matrix_to_quat_wxyz(r: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z), w >= 0, of a rotation matrix."""
    m = np.asarray(r, dtype=np.float64)
    t = np.trace(m)
    if t > 0:
        s = 2.0 * math.sqrt(1.0 + t)
        q = [0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
    else:
        i = int(np.argmax(np.diag(m)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * math.sqrt(1.0 + m[i, i] - m[j, j] - m[k, k])
        q = [0.0, 0.0, 0.0, 0.0]
        q[0] = (m[k, j] - m[j, k]) / s
        q[1 + i] = 0.25 * s
        q[1 + j] = (m[j, i] + m[i, j]) / s
        q[1 + k] = (m[k, i] + m[i, k]) / s
    qa = np.array(q)
    qa /= np.linalg.norm(qa)
    return qa if qa[0] >= 0 else -qa


def rotation_error_deg(r_est: np.ndarray, r_true: np.ndarray) -> float:
    """Angle of r_est r_true^T, degrees."""
    c = (np.trace(r_est @ r_true.T) - 1.0) / 2.0
    return math.degrees(math.acos(min(1.0, max(-1.0, c))))


def centre_of(r: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Camera centre in the world of camera_from_world (r, t): c = -r^T t."""
    return -r.T @ t


def tangent_noise(rng: np.random.Generator, bearings: np.ndarray, sigma: float) -> np.ndarray:
    """Bearings turned by isotropic tangent-plane noise of `sigma` rad per axis."""
    n = rng.normal(scale=sigma, size=bearings.shape)
    n -= np.sum(n * bearings, axis=1, keepdims=True) * bearings
    out = bearings + n
    return out / np.linalg.norm(out, axis=1, keepdims=True)


def pixels_from_bearings_equirect(bearings: np.ndarray, width: int, height: int) -> np.ndarray:
    """gucr's (and COLMAP's) equirectangular projection: centre looks along +z."""
    x, y, z = bearings[:, 0], bearings[:, 1], bearings[:, 2]
    lon = np.arctan2(x, z)
    lat = np.arctan2(-y, np.hypot(x, z))
    return np.stack([(lon / (2 * math.pi) + 0.5) * width, (0.5 - lat / math.pi) * height], axis=1)


def generate_problem(geometry: str, size: int, seed: int) -> dict[str, Any]:
    """One problem: correspondences with a known pose, half of them outliers.

    Inliers are true projections with noise; outliers keep their observation
    but get a random 3D point drawn in the bounding box of the inlier points.
    """
    rng = np.random.default_rng(seed)
    rotation = random_rotation(rng)  # camera_from_world
    centre = rng.uniform(-CENTRE_RANGE_M, CENTRE_RANGE_M, size=3)
    translation = -rotation @ centre
    depth = rng.uniform(*DEPTH_RANGE_M, size=size)
    out: dict[str, Any] = {}
    if geometry == "pinhole":
        cam = PINHOLE
        pix_true = np.stack([rng.uniform(0, cam["width"], size), rng.uniform(0, cam["height"], size)], axis=1)
        rays = np.stack([(pix_true[:, 0] - cam["cx"]) / cam["fx"],
                         (pix_true[:, 1] - cam["cy"]) / cam["fy"], np.ones(size)], axis=1)
        points_in_camera = rays * depth[:, None]  # z = depth
        pixels = pix_true + rng.normal(scale=PIXEL_NOISE_PX, size=pix_true.shape)
        out["pixels"] = pixels
        rays_obs = np.stack([(pixels[:, 0] - cam["cx"]) / cam["fx"],
                             (pixels[:, 1] - cam["cy"]) / cam["fy"], np.ones(size)], axis=1)
        out["bearings"] = rays_obs / np.linalg.norm(rays_obs, axis=1, keepdims=True)
        out["camera"] = dict(cam)
    elif geometry == "sphere":
        b_true = rng.normal(size=(size, 3))
        b_true /= np.linalg.norm(b_true, axis=1, keepdims=True)
        points_in_camera = b_true * depth[:, None]  # distance = depth
        bearings = tangent_noise(rng, b_true, ANGULAR_NOISE_RAD)
        out["bearings"] = bearings
        out["pixels"] = pixels_from_bearings_equirect(bearings, PANORAMA["width"], PANORAMA["height"])
        out["camera"] = dict(PANORAMA)
    else:
        raise ValueError(f"unknown geometry {geometry!r}")
    points = (points_in_camera - translation) @ rotation  # R^T (x_cam - t)
    inlier = np.ones(size, dtype=bool)
    outliers = rng.choice(size, size=int(round(OUTLIER_RATIO * size)), replace=False)
    inlier[outliers] = False
    lo, hi = points[inlier].min(axis=0), points[inlier].max(axis=0)
    points[outliers] = rng.uniform(lo, hi, size=(len(outliers), 3))
    out.update(points=points, inlier=inlier, rotation=rotation, translation=translation, centre=centre)
    return out


def generator_fingerprint(spec: SetSpec) -> str:
    """A hash of everything that shapes a set's problems, to detect stale data on disk.

    The number of problems is left out: problem i is the same in a 3-problem
    (quick) and a 10-problem set, so a longer run only adds problems.
    """
    blob = json.dumps({
        "v": GENERATOR_VERSION, "geometry": spec.geometry, "size": spec.size, "seed": spec.seed,
        "pinhole": PINHOLE,
        "panorama": PANORAMA, "noise_px": PIXEL_NOISE_PX, "depth": DEPTH_RANGE_M,
        "centre": CENTRE_RANGE_M, "outliers": OUTLIER_RATIO,
    }, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def problem_dirs(data_dir: Path, spec: SetSpec) -> list[Path]:
    return [data_dir / spec.name / f"problem-{i:02d}" for i in range(spec.problems)]


def ensure_set(data_dir: Path, spec: SetSpec, log: Callable[[str], None]) -> list[Path]:
    """Writes the set's missing problems under data_dir (all of them if stale)."""
    set_dir = data_dir / spec.name
    meta_path = set_dir / "meta.json"
    fingerprint = generator_fingerprint(spec)
    dirs = problem_dirs(data_dir, spec)
    try:
        meta = json.loads(meta_path.read_text())
    except (OSError, json.JSONDecodeError):
        meta = {}
    if meta.get("fingerprint") != fingerprint and set_dir.exists():
        shutil.rmtree(set_dir)
    todo = [(i, d) for i, d in enumerate(dirs) if not (d / "truth.json").exists()]
    if not todo:
        return dirs
    log(f"generating {spec.name}: {len(todo)} problems of {spec.size} correspondences")
    set_dir.mkdir(parents=True, exist_ok=True)
    meta_path.write_text(json.dumps({"fingerprint": fingerprint, "generator_version": GENERATOR_VERSION,
                                     "geometry": spec.geometry, "size": spec.size, "seed": spec.seed},
                                    indent=2) + "\n")
    for i, d in todo:
        if d.exists():
            shutil.rmtree(d)
        d.mkdir(parents=True)
        p = generate_problem(spec.geometry, spec.size, spec.seed * 1000 + i)
        np.save(d / "points_in_world.npy", p["points"])
        np.save(d / "bearings.npy", p["bearings"])
        np.save(d / "pixels.npy", p["pixels"])
        np.save(d / "inlier_mask.npy", p["inlier"])
        (d / "camera.json").write_text(json.dumps(p["camera"], indent=2) + "\n")
        (d / "truth.json").write_text(json.dumps({
            "camera_from_world": {"quaternion_wxyz": matrix_to_quat_wxyz(p["rotation"]).tolist(),
                                  "translation": p["translation"].tolist()},
            "rotation": p["rotation"].tolist(),
            "camera_centre_in_world": p["centre"].tolist(),
            "geometry": spec.geometry,
            "num_inliers": int(p["inlier"].sum()),
            "seed": spec.seed * 1000 + i,
        }, indent=2) + "\n")
    return dirs


def load_problem(d: Path) -> dict[str, Any]:
    truth = json.loads((d / "truth.json").read_text())
    return {
        "dir": d,
        "points": np.ascontiguousarray(np.load(d / "points_in_world.npy"), dtype=np.float64),
        "bearings": np.ascontiguousarray(np.load(d / "bearings.npy"), dtype=np.float64),
        "pixels": np.ascontiguousarray(np.load(d / "pixels.npy"), dtype=np.float64),
        "camera": json.loads((d / "camera.json").read_text()),
        "rotation": np.array(truth["rotation"]),
        "translation": np.array(truth["camera_from_world"]["translation"]),
        "centre": np.array(truth["camera_centre_in_world"]),
        "geometry": truth["geometry"],
    }


# --------------------------------------------------------------------------
# Threshold conversions (0.22 degrees into each peer's units)
# --------------------------------------------------------------------------


def pinhole_threshold_px(threshold_deg: float, focal_px: float) -> float:
    """Image-plane threshold equal to the angle at the principal point.

    Away from the principal point the same pixel distance is a smaller angle
    (by cos^2 of the off-axis angle radially, cos tangentially): image-plane
    peers are somewhat stricter there than gucr's angular test.
    """
    return focal_px * math.tan(math.radians(threshold_deg))


def equirect_threshold_px(threshold_deg: float, width: int) -> float:
    """Panorama pixels of the angle along the equator (W pixels per 2 pi).

    pycolmap's EQUIRECTANGULAR ``cam_from_img_threshold`` divides by exactly
    this scale, so its internal threshold is the angle again.
    """
    return math.radians(threshold_deg) * width / (2.0 * math.pi)


# --------------------------------------------------------------------------
# Cube rig for PoseLib's generalized absolute pose
# --------------------------------------------------------------------------


def cube_face_rotations() -> list[np.ndarray]:
    """face_from_panorama rotations of the six faces (+z, +x, -z, -x, -y, +y).

    Each row triple is (x', y', z') with z' the face normal and x' = y' x z'.
    """
    faces = []
    for normal, down in [((0, 0, 1), (0, 1, 0)), ((1, 0, 0), (0, 1, 0)), ((0, 0, -1), (0, 1, 0)),
                         ((-1, 0, 0), (0, 1, 0)), ((0, -1, 0), (0, 0, 1)), ((0, 1, 0), (0, 0, -1))]:
        z = np.array(normal, dtype=np.float64)
        y = np.array(down, dtype=np.float64)
        faces.append(np.stack([np.cross(y, z), y, z]))
    return faces


def assign_cube_faces(bearings: np.ndarray) -> tuple[np.ndarray, list[np.ndarray]]:
    """Face index of each bearing and its pixel on that face's pinhole camera."""
    faces = cube_face_rotations()
    normals = np.stack([f[2] for f in faces])
    face = np.argmax(bearings @ normals.T, axis=1)
    pixels = np.empty((len(bearings), 2))
    for k, r in enumerate(faces):
        sel = face == k
        p = bearings[sel] @ r.T
        pixels[sel, 0] = CUBE_FACE_F * p[:, 0] / p[:, 2] + CUBE_FACE_SIZE / 2
        pixels[sel, 1] = CUBE_FACE_F * p[:, 1] / p[:, 2] + CUBE_FACE_SIZE / 2
    return face, [pixels[face == k] for k in range(len(faces))]


# --------------------------------------------------------------------------
# Methods
# --------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Method:
    """One way of solving a problem."""

    key: str
    library: str  # gucr, opencv, poselib, pycolmap
    label: str
    mode: str  # fixed or adaptive
    geometries: tuple[str, ...]
    note: str = ""
    params: tuple[tuple[str, Any], ...] = ()

    def param(self, name: str, default: Any = None) -> Any:
        return dict(self.params).get(name, default)


def all_methods() -> list[Method]:
    both = ("pinhole", "sphere")
    pin = ("pinhole",)
    sph = ("sphere",)
    m: list[Method] = []
    for mode in ("fixed", "adaptive"):
        m.append(Method(f"gucr-p3p-{mode}", "gucr", "gucr P3P, 1 thread", mode, both,
                        params=(("solver", "p3p"), ("parallel", False))))
    m.append(Method("gucr-p3p-fixed-par", "gucr", "gucr P3P, all threads", "fixed", both,
                    params=(("solver", "p3p"), ("parallel", True))))
    m.append(Method("gucr-epnp4-fixed", "gucr", "gucr EPnP(4), 1 thread", "fixed", both,
                    params=(("solver", "epnp4"), ("parallel", False))))
    cv_flags = [("EPNP", "SOLVEPNP_EPNP", "minimal sets: EPnP on 5 points"),
                ("P3P", "SOLVEPNP_P3P", "minimal sets: P3P on 4 points; final fit EPnP"),
                ("SQPNP", "SOLVEPNP_SQPNP", "minimal sets: EPnP on 5 points; final fit SQPnP"),
                ("USAC_DEFAULT", "USAC_DEFAULT", "USAC"),
                ("USAC_FAST", "USAC_FAST", "USAC"),
                ("USAC_ACCURATE", "USAC_ACCURATE", "USAC")]
    for mode in ("fixed", "adaptive"):
        for short, flag, note in cv_flags:
            m.append(Method(f"opencv-{short.lower()}-{mode}", "opencv", f"OpenCV {short}", mode, pin,
                            note=note, params=(("flag", flag),)))
    for mode in ("fixed", "adaptive"):
        m.append(Method(f"poselib-{mode}", "poselib", "PoseLib absolute", mode, pin))
    for mode in ("fixed", "adaptive"):
        m.append(Method(f"poselib-rig-{mode}", "poselib", "PoseLib generalized (cube rig)", mode, sph,
                        note="6 pinhole faces, 90 deg each", params=(("rig", True),)))
    for mode in ("fixed", "adaptive"):
        m.append(Method(f"pycolmap-{mode}", "pycolmap", "pycolmap absolute", mode, both,
                        note="PINHOLE / EQUIRECTANGULAR camera"))
    return m


#: Why a peer is absent on full-sphere sets (shown in the table).
CANNOT_RUN_SPHERE = {
    "opencv": "cannot represent points behind the camera (pinhole only)",
    "poselib-absolute": "no spherical camera model (an unknown name such as SPHERICAL becomes a NULL model): see the cube rig",
}


# --------------------------------------------------------------------------
# Workers: one process per peer library
# --------------------------------------------------------------------------


def time_call(fn: Callable[[], Any], repeats: int) -> tuple[Any, list[float]]:
    """Calls fn `repeats` times; returns the first result and every duration."""
    times = []
    first = None
    for i in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
        if i == 0:
            first = out
    return first, times


def largest_confidence_below_one() -> float:
    return float(np.nextafter(1.0, 0.0))


def opencv_iteration_bound(confidence: float, inlier_ratio: float, sample_size: int, cap: int) -> int:
    """OpenCV's RANSACUpdateNumIters: log(1 - conf) / log(1 - w^n), at most `cap`."""
    num = math.log(max(1.0 - confidence, sys.float_info.min))
    denom = math.log(1.0 - inlier_ratio**sample_size)
    return min(cap, math.ceil(num / denom))


def run_opencv(method: Method, prob: dict[str, Any], s: Settings, seed: int) -> dict[str, Any]:
    import cv2

    cv2.setNumThreads(1)
    cam = prob["camera"]
    k = np.array([[cam["fx"], 0, cam["cx"]], [0, cam["fy"], cam["cy"]], [0, 0, 1]], dtype=np.float64)
    dist = np.zeros(5)
    obj = prob["points"]
    img = prob["pixels"]
    thr = pinhole_threshold_px(s.threshold_deg, 0.5 * (cam["fx"] + cam["fy"]))
    flag_name = method.param("flag")
    flag = getattr(cv2, flag_name)
    if method.mode == "adaptive":
        conf = s.confidence
    elif flag_name.startswith("USAC"):
        conf = 1.0  # USAC accepts 1.0 and then runs every one of iterationsCount
    else:
        conf = largest_confidence_below_one()  # classic RANSAC asserts confidence < 1

    def call():
        cv2.setRNGSeed(seed)
        return cv2.solvePnPRansac(obj, img, k, dist, iterationsCount=s.iterations,
                                  reprojectionError=thr, confidence=conf, flags=flag)

    (ok, rvec, tvec, inliers), times = time_call(call, s.repeats)
    if not ok:
        return {"status": "failed", "error": "solvePnPRansac returned false", "times": times}
    r, _ = cv2.Rodrigues(rvec)
    return {"status": "ok", "rotation": r.tolist(), "translation": tvec.ravel().tolist(), "times": times,
            "num_inliers": 0 if inliers is None else len(inliers),
            "settings": {"reprojectionError_px": thr, "confidence": conf, "iterationsCount": s.iterations}}


def poselib_ransac_options(method: Method, s: Settings, seed: int, thr_px: float) -> dict[str, Any]:
    opt = {"max_reproj_error": thr_px, "max_iterations": s.iterations, "seed": seed}
    if method.mode == "fixed":
        opt["min_iterations"] = s.iterations
    else:
        opt["min_iterations"] = 0
        opt["success_prob"] = s.confidence
    return opt


def run_poselib(method: Method, prob: dict[str, Any], s: Settings, seed: int) -> dict[str, Any]:
    import poselib

    if method.param("rig"):
        face, face_pixels = assign_cube_faces(prob["bearings"])
        rotations = cube_face_rotations()
        keep = [k for k in range(len(rotations)) if len(face_pixels[k]) > 0]
        pts2d = [np.ascontiguousarray(face_pixels[k]) for k in keep]
        pts3d = [np.ascontiguousarray(prob["points"][face == k]) for k in keep]
        exts = []
        cams = []
        for k in keep:
            pose = poselib.CameraPose()
            pose.q = matrix_to_quat_wxyz(rotations[k])
            pose.t = np.zeros(3)
            exts.append(pose)
            c = CUBE_FACE_SIZE / 2
            cams.append(poselib.Camera("PINHOLE", [CUBE_FACE_F, CUBE_FACE_F, c, c], CUBE_FACE_SIZE, CUBE_FACE_SIZE))
        models = {c.model_name() for c in cams}
        if models != {"PINHOLE"}:
            return {"status": "failed", "error": f"PoseLib reports camera models {sorted(models)}, not PINHOLE"}
        thr = pinhole_threshold_px(s.threshold_deg, CUBE_FACE_F)
        opt = poselib_ransac_options(method, s, seed, thr)

        def call():
            return poselib.estimate_generalized_absolute_pose(pts2d, pts3d, exts, cams, opt, {})
    else:
        cam = prob["camera"]
        camera = poselib.Camera("PINHOLE", [cam["fx"], cam["fy"], cam["cx"], cam["cy"]], cam["width"], cam["height"])
        if camera.model_name() != "PINHOLE":
            return {"status": "failed", "error": f"PoseLib reports camera model {camera.model_name()}, not PINHOLE"}
        thr = pinhole_threshold_px(s.threshold_deg, 0.5 * (cam["fx"] + cam["fy"]))
        opt = poselib_ransac_options(method, s, seed, thr)
        pts2d, pts3d = prob["pixels"], prob["points"]

        def call():
            return poselib.estimate_absolute_pose(pts2d, pts3d, camera, opt, {})

    (pose, info), times = time_call(call, s.repeats)
    return {"status": "ok", "rotation": np.asarray(pose.R).tolist(), "translation": np.asarray(pose.t).tolist(),
            "times": times, "num_inliers": int(info.get("num_inliers", 0)),
            "iterations": int(info.get("iterations", 0)),
            "settings": {k: v for k, v in opt.items()}}


def run_pycolmap(method: Method, prob: dict[str, Any], s: Settings, seed: int) -> dict[str, Any]:
    import pycolmap

    cam = prob["camera"]
    if cam["model"] == "pinhole":
        camera = pycolmap.Camera(model="PINHOLE", width=cam["width"], height=cam["height"],
                                 params=[cam["fx"], cam["fy"], cam["cx"], cam["cy"]])
        thr = pinhole_threshold_px(s.threshold_deg, 0.5 * (cam["fx"] + cam["fy"]))
    else:
        camera = pycolmap.Camera(model="EQUIRECTANGULAR", width=cam["width"], height=cam["height"],
                                 params=[float(cam["width"]), float(cam["height"])])
        thr = equirect_threshold_px(s.threshold_deg, cam["width"])
    if not camera.verify_params():
        return {"status": "failed", "error": f"pycolmap rejects the camera {camera}"}
    opts = pycolmap.AbsolutePoseEstimationOptions()
    opts.ransac.max_error = thr
    opts.ransac.min_inlier_ratio = 0.01
    opts.ransac.max_num_trials = s.iterations
    opts.ransac.random_seed = seed
    opts.ransac.num_threads = 1
    if method.mode == "fixed":
        opts.ransac.min_num_trials = s.iterations
    else:
        opts.ransac.min_num_trials = 0
        opts.ransac.confidence = s.confidence
    refine = pycolmap.AbsolutePoseRefinementOptions()
    pts2d, pts3d = prob["pixels"], prob["points"]

    def call():
        return pycolmap.estimate_and_refine_absolute_pose(pts2d, pts3d, camera, opts, refine)

    out, times = time_call(call, s.repeats)
    if out is None:
        return {"status": "failed", "error": "estimate_and_refine_absolute_pose returned None", "times": times}
    rig = out["cam_from_world"]
    return {"status": "ok", "rotation": np.asarray(rig.rotation.matrix()).tolist(),
            "translation": np.asarray(rig.translation).ravel().tolist(), "times": times,
            "num_inliers": int(out.get("num_inliers", 0)),
            "settings": {"max_error_px": thr, "min_num_trials": opts.ransac.min_num_trials,
                         "max_num_trials": opts.ransac.max_num_trials, "confidence": opts.ransac.confidence,
                         "camera_from_img_threshold_rad": float(camera.cam_from_img_threshold(thr))}}


RUNNERS = {"opencv": run_opencv, "poselib": run_poselib, "pycolmap": run_pycolmap}


def library_version(library: str) -> str:
    if library == "opencv":
        import cv2
        return cv2.__version__
    if library == "poselib":
        import poselib
        return getattr(poselib, "__version__", "?")
    if library == "pycolmap":
        import pycolmap
        return pycolmap.__version__
    raise ValueError(library)


def worker_main(args: argparse.Namespace) -> int:
    """Runs one library's methods on one problem, appending JSON lines to a file."""
    library = args.worker
    settings = Settings(args.threshold_deg, args.iterations, args.confidence, args.repeats)
    keys = set(args.worker_methods.split(","))
    methods = [m for m in all_methods() if m.key in keys]
    with open(args.result_file, "a", encoding="utf-8") as out:
        try:
            version = library_version(library)
        except ImportError as err:
            out.write(json.dumps({"library": library, "import_error": str(err)}) + "\n")
            return 0
        out.write(json.dumps({"library": library, "version": version}) + "\n")
        out.flush()
        prob = load_problem(args.problem_dir)
        for m in methods:
            try:
                res = RUNNERS[library](m, prob, settings, args.seed)
            except Exception as err:  # noqa: BLE001 - a peer's failure is a result
                res = {"status": "failed", "error": f"{type(err).__name__}: {err}"}
            res.update(method=m.key, problem=str(args.problem_dir))
            out.write(json.dumps(res) + "\n")
            out.flush()
    return 0


# --------------------------------------------------------------------------
# gucr
# --------------------------------------------------------------------------


def run_gucr(gucr: Path, method: Method, prob_dir: Path, geometry: str, s: Settings, seed: int) -> dict[str, Any]:
    cmd = [str(gucr), "pnp", "--points", str(prob_dir / "points_in_world.npy")]
    if geometry == "pinhole":
        cmd += ["--pixels", str(prob_dir / "pixels.npy"), "--camera", str(prob_dir / "camera.json")]
    else:
        cmd += ["--bearings", str(prob_dir / "bearings.npy")]
    cmd += ["--iterations", str(s.iterations), "--threshold-deg", repr(s.threshold_deg),
            "--solver", method.param("solver"), "--seed", str(seed), "--repeat", str(s.repeats),
            "--confidence", repr(s.confidence)]
    cmd += ["--no-adaptive"] if method.mode == "fixed" else ["--adaptive"]
    if not method.param("parallel"):
        cmd += ["--no-parallel"]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600, check=False)
    except (OSError, subprocess.TimeoutExpired) as err:
        return {"status": "failed", "error": f"{type(err).__name__}: {err}"}
    if proc is None:
        header["crash"] = timed_out
    elif proc.returncode != 0:
        msg = proc.stderr.strip().splitlines()
        return {"status": "failed", "error": f"exit {proc.returncode}: {msg[0] if msg else ''}"}
    try:
        out = json.loads(proc.stdout)
        q = out["pose"]["quaternion_wxyz"]
        return {"status": "ok", "rotation": quat_wxyz_to_matrix(q).tolist(),
                "translation": list(out["pose"]["translation"]), "times": list(out["timing"]["all_secs"]),
                "num_inliers": int(out["num_inliers"]), "iterations": int(out["iterations"])}
    except (json.JSONDecodeError, KeyError, TypeError) as err:
        return {"status": "failed", "error": f"unreadable gucr output ({err}): {proc.stdout[:200]}"}


def gucr_version(gucr: Path) -> str:
    try:
        out = subprocess.run([str(gucr), "version"], capture_output=True, text=True, check=True,
                             timeout=30).stdout.strip()
        return out.removeprefix("gucr ")
    except (OSError, subprocess.SubprocessError):
        return "?"


# --------------------------------------------------------------------------
# Aggregation and reporting
# --------------------------------------------------------------------------


def median(xs: list[float]) -> float:
    return float(np.median(xs)) if xs else float("nan")


def summarise(method: Method, results: list[dict[str, Any]], truths: dict[str, dict[str, Any]],
              expected: int) -> dict[str, Any]:
    """Median over problems of per-problem median time and the errors."""
    ok = [r for r in results if r.get("status") == "ok"]
    times, rot, pos, inl, its, found = [], [], [], [], [], 0
    for r in ok:
        t = truths[r["problem"]]
        r_est = np.array(r["rotation"])
        t_est = np.array(r["translation"])
        re = rotation_error_deg(r_est, t["rotation"])
        pe = float(np.linalg.norm(centre_of(r_est, t_est) - t["centre"]))
        r["rotation_error_deg"], r["position_error_m"] = re, pe
        rot.append(re)
        pos.append(pe)
        times.append(median(r["times"]))
        inl.append(r.get("num_inliers", 0))
        if "iterations" in r:
            its.append(r["iterations"])
        found += re < FOUND_ROT_DEG and pe < FOUND_POS_M
    failures = [r.get("error", "?") for r in results if r.get("status") != "ok"]
    missing = expected - len(results)
    return {"method": method.key, "label": method.label, "library": method.library, "mode": method.mode,
            "note": method.note, "problems": expected, "solved": len(ok), "found": found,
            "median_time_s": median(times), "median_rotation_error_deg": median(rot),
            "median_position_error_m": median(pos), "median_inliers": median(inl),
            "median_iterations": median(its) if its else None,
            "failures": failures[:3], "num_failures": len(failures), "missing": missing}


def fmt(x: float | None, spec: str) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    return format(x, spec)


def machine_info() -> dict[str, Any]:
    cpu = "?"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        cpu = platform.processor() or "?"
    try:
        nproc = int(subprocess.run(["nproc"], capture_output=True, text=True, check=True).stdout)
    except (OSError, subprocess.SubprocessError, ValueError):
        nproc = os.cpu_count() or 0
    try:
        commit = subprocess.run(["git", "-C", str(REPO), "rev-parse", "--short", "HEAD"], capture_output=True,
                                text=True, check=True).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        commit = "?"
    try:
        load = [round(x, 2) for x in os.getloadavg()]
    except OSError:
        load = []
    return {"cpu": cpu, "nproc": nproc, "host": platform.node(), "os": platform.platform(), "loadavg_start": load,
            "python": platform.python_version(), "numpy": np.__version__, "commit": commit}


def reference_key(row: dict[str, Any]) -> str:
    """The gucr row a method's time is compared with: same mode, 1 thread."""
    return f"gucr-p3p-{row['mode']}"


def render_table(report: dict[str, Any]) -> str:
    lines = ["| set | method | mode | median time (ms) | time / gucr | rot. err. (deg) | pos. err. (mm) "
             "| inliers | iters | found | note |",
             "|---|---|---|---:|---:|---:|---:|---:|---:|---:|---|"]
    for set_name, rows in report["sets"].items():
        by_key = {r["method"]: r for r in rows}
        for r in rows:
            if r.get("skipped"):
                lines.append(f"| {set_name} | {r['label']} | {r['mode']} | - | - | - | - | - | - | - "
                             f"| cannot run: {r['skipped']} |")
                continue
            ref = by_key.get(reference_key(r))
            ratio = (r["median_time_s"] / ref["median_time_s"]
                     if ref and ref["solved"] and r["solved"] and ref["median_time_s"] > 0 else float("nan"))
            note = r["note"]
            if r.get("unavailable"):
                note = f"NOT RUN: {r['unavailable']}"
            elif r["num_failures"] or r["missing"]:
                bad = f"{r['num_failures']} failed" + (f", {r['missing']} crashed/missing" if r["missing"] else "")
                note = f"{bad}: {'; '.join(r['failures'])[:160]}" + (f" ({note})" if note else "")
            lines.append(
                f"| {set_name} | {r['label']} | {r['mode']} | {fmt(r['median_time_s'] * 1e3, '.2f')} "
                f"| {fmt(ratio, '.2f')} | {fmt(r['median_rotation_error_deg'], '.4f')} "
                f"| {fmt(r['median_position_error_m'] * 1e3, '.1f')} | {fmt(r['median_inliers'], '.0f')} "
                f"| {fmt(r['median_iterations'], '.0f')} | {r['found']}/{r['problems']} | {note} |")
    return "\n".join(lines)


#: The peer gucr's accuracy is held against, per geometry: PoseLib's own
#: estimator on pinhole sets, its generalized cube rig on full-sphere sets.
ACCURACY_PEER = {"pinhole": "poselib", "sphere": "poselib-rig"}


def render_accuracy(report: dict[str, Any]) -> str:
    """gucr P3P against PoseLib problem by problem: medians can tie within
    noise on a few problems, so the table also gives means and how often
    gucr's error is at most the peer's on the same problem."""
    lines = ["| set | mode | peer | rot. err. median gucr / peer (deg) | rot. err. mean gucr / peer "
             "| pos. err. median gucr / peer (mm) | pos. err. mean gucr / peer | gucr <= peer: rot., pos. |",
             "|---|---|---|---:|---:|---:|---:|---:|"]
    for set_name, raw in report["raw"].items():
        peer_prefix = ACCURACY_PEER["sphere" if set_name.startswith("sphere") else "pinhole"]
        for mode in ("fixed", "adaptive"):
            def errors(key: str) -> dict[str, tuple[float, float]]:
                return {e["problem"]: (e["rotation_error_deg"], e["position_error_m"] * 1e3) for e in raw
                        if e.get("method") == key and e.get("status") == "ok" and "rotation_error_deg" in e}
            ours, theirs = errors(f"gucr-p3p-{mode}"), errors(f"{peer_prefix}-{mode}")
            common = sorted(set(ours) & set(theirs))
            if not common:
                continue
            a = np.array([ours[k] for k in common])
            b = np.array([theirs[k] for k in common])
            lines.append(
                f"| {set_name} | {mode} | {peer_prefix} ({len(common)} problems) "
                f"| {np.median(a[:, 0]):.4f} / {np.median(b[:, 0]):.4f} | {a[:, 0].mean():.4f} / {b[:, 0].mean():.4f} "
                f"| {np.median(a[:, 1]):.2f} / {np.median(b[:, 1]):.2f} | {a[:, 1].mean():.2f} / {b[:, 1].mean():.2f} "
                f"| {np.mean(a[:, 0] <= b[:, 0]):.0%}, {np.mean(a[:, 1] <= b[:, 1]):.0%} |")
    return "\n".join(lines) if len(lines) > 2 else ""


def render_markdown(report: dict[str, Any]) -> str:
    m = report["machine"]
    s = report["settings"]
    v = report["versions"]
    out = [f"# gucr pose engine vs peers: {report['date']}{' (quick)' if report['quick'] else ''}", "",
           f"Machine: {m['cpu']}, nproc {m['nproc']}, {m['os']}; commit {m['commit']}; "
           f"load average (1, 5, 15 min) {m['loadavg_start']} at the start, {m.get('loadavg_end')} at the end "
           f"(a load above nproc means other work shared the cores and the times are inflated); "
           f"run took {report.get('elapsed_s', 0):.0f} s.",
           f"Versions: {', '.join(f'{k} {val}' for k, val in v.items())}.", "",
           f"Settings: threshold {s['threshold_deg']} deg, {s['iterations']} iterations, adaptive confidence "
           f"{s['confidence']}, {s['repeats']} timed repeats per problem; "
           f"{report['problems_per_set']} problems per set, {int(OUTLIER_RATIO * 100)}% outliers.", "",
           render_table(report), ""]
    accuracy = render_accuracy(report)
    if accuracy:
        out += ["## Accuracy against PoseLib, problem by problem", "", accuracy, ""]
    out += ["## Notes", ""]
    out += [f"- {n}" for n in report["notes"]]
    out += ["", f"Reproduce: `{report['command']}`", ""]
    return "\n".join(out)


def build_notes(s: Settings) -> list[str]:
    return [
        "Time: median over problems of the median over repeats; `time.perf_counter` around the peer call only "
        "(inputs prepared beforehand); gucr's figure is measured inside gucr (`gucr pnp --repeat`) around "
        "unprojection + RANSAC + refinement, file I/O and process start excluded.",
        "time / gucr: the method's median time divided by gucr P3P on 1 thread in the same mode "
        "(fixed or adaptive). Every peer runs single-threaded (cv2.setNumThreads(1), pycolmap num_threads=1).",
        f"found: problems solved within {FOUND_ROT_DEG} deg and {FOUND_POS_M * 1000:.0f} mm of the truth. "
        "Position error is the distance between camera centres.",
        f"Pinhole sets: {PINHOLE['width']}x{PINHOLE['height']}, f={PINHOLE['fx']:.0f} px, points 2-20 m in front, "
        f"noise {PIXEL_NOISE_PX} px. Full-sphere sets: bearings uniform on the sphere (half behind the camera), "
        f"tangent noise {ANGULAR_NOISE_RAD * 1e3:.1f} mrad ({math.degrees(ANGULAR_NOISE_RAD):.3f} deg, the same "
        "angle as 0.5 px at f=500). Outliers: a random 3D point in the inliers' bounding box.",
        f"Threshold {s.threshold_deg} deg: gucr tests the angle itself. Image-plane peers get "
        f"f*tan({s.threshold_deg} deg) = {pinhole_threshold_px(s.threshold_deg, PINHOLE['fx']):.3f} px, exact at "
        "the principal point and stricter off-axis (radially by cos^2 of the off-axis angle: x0.61 at the "
        "640x480 corners, x1/3 at cube-face corners).",
        f"pycolmap EQUIRECTANGULAR ({PANORAMA['width']}x{PANORAMA['height']} panorama): "
        f"{equirect_threshold_px(s.threshold_deg, PANORAMA['width']):.4f} px = {s.threshold_deg} deg * W / 2pi, "
        "which its cam_from_img_threshold turns back into the angle in radians. Its residual is however "
        "measured in panorama pixels, where a longitude error grows as 1/cos(latitude), so its test is "
        "stricter towards the poles and it keeps fewer of the true inliers (see the inliers column; every "
        "set has 50% true inliers).",
        "PoseLib generalized: each bearing is assigned to the cube face it points through (6 PINHOLE cameras, "
        f"f={CUBE_FACE_F:.0f} px, 90 deg each, shared centre); threshold "
        f"{pinhole_threshold_px(s.threshold_deg, CUBE_FACE_F):.3f} px. The camera model PoseLib reports is "
        "checked to be PINHOLE.",
        "Fixed mode: exactly 1000 iterations for gucr (--no-adaptive), PoseLib (min_iterations = max_iterations "
        "= 1000), pycolmap (min_num_trials = max_num_trials = 1000) and OpenCV USAC (confidence = 1.0, "
        "which USAC accepts and then runs every iteration: 100000 iterations take ~100x as long as 1000). "
        "OpenCV's classic solvePnPRansac (EPNP, P3P, SQPNP) asserts confidence < 1, so "
        "exactly 1000 iterations cannot be forced there: its fixed mode uses the largest double below 1 "
        f"({largest_confidence_below_one()!r}) with iterationsCount = {s.iterations}, which still stops once "
        "the sample count for that confidence is reached: at 50% inliers about "
        f"{opencv_iteration_bound(largest_confidence_below_one(), 0.5, 4, s.iterations)} iterations for P3P "
        f"(4-point samples) and {opencv_iteration_bound(largest_confidence_below_one(), 0.5, 5, s.iterations)} "
        "for EPNP/SQPNP (5-point samples).",
        f"Adaptive mode: confidence {s.confidence}, at most {s.iterations} iterations, no minimum "
        "(PoseLib min_iterations = 0, pycolmap min_num_trials = 0); each library's own stopping rule "
        "(PoseLib and pycolmap multiply the sample count by their dyn_num_trials_mult of 3).",
        "Refinement: each library's default (gucr: its refinement; PoseLib: Cauchy bundle adjustment, "
        "loss scale 1 px; pycolmap: Ceres refinement; OpenCV: a final fit on the inliers with the chosen flag).",
        "Full-sphere sets: OpenCV " + CANNOT_RUN_SPHERE["opencv"] + "; PoseLib's absolute estimator has "
        + CANNOT_RUN_SPHERE["poselib-absolute"] + ".",
    ]


def dump_report(report: dict[str, Any]) -> str:
    """The report as JSON: readable head, one line per raw per-problem result."""
    head = {k: v for k, v in report.items() if k != "raw"}
    parts = [json.dumps(head, indent=1, default=str)[:-2], ',\n "raw": {']
    for si, (set_name, entries) in enumerate(report["raw"].items()):
        lines = []
        for e in entries:
            slim = {k: v for k, v in e.items() if k != "rotation"}
            if "rotation" in e:
                slim["quaternion_wxyz"] = matrix_to_quat_wxyz(np.array(e["rotation"])).round(12).tolist()
            if "problem" in slim:
                slim["problem"] = Path(slim["problem"]).name
            lines.append("   " + json.dumps(slim, default=str))
        parts.append(("," if si else "") + f"\n  {json.dumps(set_name)}: [\n" + ",\n".join(lines) + "\n  ]")
    parts.append("\n }\n}\n")
    return "".join(parts)


def parse_args(argv: list[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="CI smoke: 3 problems per set, 2 repeats")
    p.add_argument("--problems", type=int, help="problems per set (default 20, quick 3)")
    p.add_argument("--repeats", type=int, help="timed repeats per problem (default 5, quick 2)")
    p.add_argument("--sizes", default="2000,20000", help="correspondences per problem, comma-separated")
    p.add_argument("--geometries", default="pinhole,sphere", help="pinhole and/or sphere")
    p.add_argument("--methods", default="", help="comma-separated regular expressions over method keys")
    p.add_argument("--list-methods", action="store_true", help="print the method keys and exit")
    p.add_argument("--threshold-deg", type=float, default=0.22)
    p.add_argument("--iterations", type=int, default=1000)
    p.add_argument("--confidence", type=float, default=0.9999)
    p.add_argument("--seed", type=int, default=7, help="seed of the peers' RANSAC (+ problem index)")
    p.add_argument("--gucr", type=Path, default=DEFAULT_GUCR, help="the gucr binary (cargo build --release)")
    p.add_argument("--data-dir", type=Path, default=DEFAULT_DATA_DIR)
    p.add_argument("--results-dir", type=Path, default=DEFAULT_RESULTS_DIR)
    p.add_argument("--no-save", action="store_true", help="print only, write nothing to results-dir")
    # Internal: worker mode.
    p.add_argument("--worker", choices=sorted(RUNNERS), help=argparse.SUPPRESS)
    p.add_argument("--problem-dir", type=Path, help=argparse.SUPPRESS)
    p.add_argument("--worker-methods", help=argparse.SUPPRESS)
    p.add_argument("--result-file", help=argparse.SUPPRESS)
    return p.parse_args(argv)


def slug(text: str) -> str:
    return re.sub(r"[^a-z0-9]+", "-", text.lower()).strip("-")


def run_library_worker(library: str, methods: list[Method], problem_dir: Path, s: Settings,
                       seed: int) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """Runs a worker process on one problem; returns its header and its result lines."""
    with tempfile.NamedTemporaryFile("w+", suffix=".jsonl", delete=False) as f:
        result_file = Path(f.name)
    cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", library,
           "--problem-dir", str(problem_dir), "--worker-methods", ",".join(m.key for m in methods),
           "--result-file", str(result_file), "--threshold-deg", repr(s.threshold_deg),
           "--iterations", str(s.iterations), "--confidence", repr(s.confidence), "--repeats", str(s.repeats),
           "--seed", str(seed)]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, check=False, timeout=WORKER_TIMEOUT_S)
        timed_out = None
    except subprocess.TimeoutExpired as err:
        proc = None
        timed_out = f"worker timed out after {err.timeout:.0f} s"
    lines = [json.loads(x) for x in result_file.read_text().splitlines() if x.strip()]
    result_file.unlink(missing_ok=True)
    header = lines[0] if lines and "library" in lines[0] else {"library": library}
    if proc is None:
        header["crash"] = timed_out
    elif proc.returncode != 0:
        reason = f"signal {-proc.returncode}" if proc.returncode < 0 else f"exit {proc.returncode}"
        tail = proc.stderr.strip().splitlines()[-1:] if proc.stderr.strip() else []
        header["crash"] = f"worker crashed ({reason}){': ' + tail[0][:120] if tail else ''}"
    return header, [x for x in lines if "method" in x]


def main(argv: list[str]) -> int:
    args = parse_args(argv)
    if args.worker:
        return worker_main(args)
    methods = all_methods()
    if args.list_methods:
        for m in methods:
            print(f"{m.key:28s} {m.label} ({m.mode}; {', '.join(m.geometries)})")
        return 0
    if args.methods:
        pats = [re.compile(p) for p in args.methods.split(",") if p]
        methods = [m for m in methods if any(p.search(m.key) for p in pats)]
    problems = args.problems or (3 if args.quick else 20)
    repeats = args.repeats or (2 if args.quick else 5)
    s = Settings(args.threshold_deg, args.iterations, args.confidence, repeats)
    sizes = [int(x) for x in args.sizes.split(",") if x]
    geometries = [g for g in args.geometries.split(",") if g]
    for g in geometries:
        if g not in ("pinhole", "sphere"):
            print(f"error: unknown geometry {g!r} (pinhole, sphere)", file=sys.stderr)
            return 1

    def log(msg: str) -> None:
        print(f"[pnp_peers] {msg}", file=sys.stderr, flush=True)

    gucr_ok = args.gucr.is_file() and os.access(args.gucr, os.X_OK)
    versions: dict[str, str] = {"gucr": gucr_version(args.gucr) if gucr_ok else "missing"}
    if not gucr_ok:
        log(f"gucr binary {args.gucr} not found: build it with `cargo build --release -p gucr-cli`")
    report: dict[str, Any] = {"date": dt.datetime.now().astimezone().isoformat(timespec="seconds"),
                              "quick": bool(args.quick), "machine": machine_info(),
                              "settings": dataclasses.asdict(s), "problems_per_set": problems,
                              "versions": versions, "sets": {}, "raw": {}, "notes": build_notes(s),
                              "command": " ".join(["python", "bench/pnp_peers.py", *argv])}
    started = time.perf_counter()
    for gi, geometry in enumerate(geometries):
        for si, size in enumerate(sizes):
            spec = SetSpec(geometry, size, problems, seed=1 + 100 * gi + si)
            dirs = ensure_set(args.data_dir, spec, log)
            truths = {str(d): load_problem(d) for d in dirs}
            rows: list[dict[str, Any]] = []
            raw: list[dict[str, Any]] = []
            by_lib: dict[str, list[Method]] = {}
            for m in methods:
                if geometry in m.geometries:
                    by_lib.setdefault(m.library, []).append(m)
            results: dict[str, list[dict[str, Any]]] = {m.key: [] for m in methods}
            unavailable: dict[str, str] = {}
            log(f"{spec.name}: {', '.join(f'{lib} ({len(ms)} methods)' for lib, ms in by_lib.items())} "
                f"x {len(dirs)} problems")
            # Problem by problem, every library in turn: a change of machine load
            # during the run then affects all methods alike.
            for i, d in enumerate(dirs):
                seed = args.seed + i
                for library, lib_methods in by_lib.items():
                    if library in unavailable:
                        continue
                    if library == "gucr":
                        if not gucr_ok:
                            unavailable["gucr"] = f"{args.gucr} missing (cargo build --release -p gucr-cli)"
                            continue
                        for m in lib_methods:
                            r = run_gucr(args.gucr, m, d, geometry, s, seed)
                            r.update(method=m.key, problem=str(d))
                            results[m.key].append(r)
                        continue
                    header, lines = run_library_worker(library, lib_methods, d, s, seed)
                    if "import_error" in header:
                        unavailable[library] = (f"not installed ({header['import_error']}); "
                                                "run scripts/setup-python.sh")
                        versions[library] = "missing"
                        continue
                    versions[library] = header.get("version", "?")
                    for x in lines:
                        results[x["method"]].append(x)
                    if "crash" in header:
                        log(f"{spec.name}: {library} on {d.name}: {header['crash']}")
                        done = {x["method"] for x in lines}
                        for m in lib_methods:
                            if m.key not in done:
                                results[m.key].append({"status": "failed", "method": m.key, "problem": str(d),
                                                       "error": header["crash"]})
            for m in methods:
                if geometry not in m.geometries:
                    if m.library == "opencv":
                        rows.append({"method": m.key, "label": m.label, "mode": m.mode,
                                     "skipped": CANNOT_RUN_SPHERE["opencv"]})
                    elif m.key.startswith("poselib-") and not m.param("rig") and geometry == "sphere":
                        rows.append({"method": m.key, "label": m.label, "mode": m.mode,
                                     "skipped": CANNOT_RUN_SPHERE["poselib-absolute"]})
                    continue
                row = summarise(m, results[m.key], truths, len(dirs))
                if m.library in unavailable:
                    row["unavailable"] = unavailable[m.library]
                rows.append(row)
                raw.extend(results[m.key])
            report["sets"][spec.name] = rows
            report["raw"][spec.name] = raw
    report["elapsed_s"] = time.perf_counter() - started
    report["machine"]["loadavg_end"] = [round(x, 2) for x in os.getloadavg()]
    print()
    print(render_table(report))
    print()
    accuracy = render_accuracy(report)
    if accuracy:
        print(accuracy)
        print()
    for n in report["notes"]:
        print(f"- {n}")
    print(f"\nmachine: {report['machine']['cpu']}, nproc {report['machine']['nproc']}, load average "
          f"{report['machine']['loadavg_start']} -> {report['machine']['loadavg_end']}; "
          f"elapsed {report['elapsed_s']:.0f} s")
    if not args.no_save:
        args.results_dir.mkdir(parents=True, exist_ok=True)
        stem = (f"pnp_peers_{report['date'][:10]}_{slug(report['machine']['cpu'])}-{report['machine']['nproc']}c"
                + ("_quick" if args.quick else ""))
        (args.results_dir / f"{stem}.md").write_text(render_markdown(report))
        (args.results_dir / f"{stem}.json").write_text(dump_report(report))
        log(f"wrote {args.results_dir / stem}.md and .json")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
