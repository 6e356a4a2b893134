"""Checks of the benchmark's geometry: generated truth, conversions, cube rig.

Run with `.venv/bin/python -m pytest bench`.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import pnp_peers as pp


@pytest.mark.parametrize("geometry", ["pinhole", "sphere"])
def test_generated_inliers_agree_with_the_true_pose(geometry: str) -> None:
    p = pp.generate_problem(geometry, 400, seed=3)
    r, t, inl = p["rotation"], p["translation"], p["inlier"]
    assert np.allclose(r @ r.T, np.eye(3), atol=1e-12)
    assert np.allclose(pp.centre_of(r, t), p["centre"])
    assert inl.sum() == 200
    in_cam = p["points"] @ r.T + t
    dirs = in_cam / np.linalg.norm(in_cam, axis=1, keepdims=True)
    angle = np.degrees(np.arccos(np.clip(np.sum(dirs * p["bearings"], axis=1), -1, 1)))
    # Noise is 0.057 deg per axis: inliers lie well inside 0.3 deg, outliers far outside.
    assert np.max(angle[inl]) < 0.3
    assert np.median(angle[~inl]) > 5.0
    if geometry == "pinhole":
        cam = p["camera"]
        proj = in_cam[inl, :2] / in_cam[inl, 2:] * cam["fx"] + [cam["cx"], cam["cy"]]
        assert np.max(np.abs(proj - p["pixels"][inl])) < 5 * pp.PIXEL_NOISE_PX
    else:
        assert 0.4 < np.mean(p["bearings"][:, 2] < 0) < 0.6  # half behind the camera


def test_quaternion_round_trip() -> None:
    rng = np.random.default_rng(1)
    for _ in range(50):
        r = pp.random_rotation(rng)
        q = pp.matrix_to_quat_wxyz(r)
        assert q[0] >= 0
        assert np.allclose(pp.quat_wxyz_to_matrix(q), r, atol=1e-12)
    # The world convention's horizontal camera looking along +x.
    r = np.array([[0, -1, 0], [0, 0, -1], [1, 0, 0]], dtype=float)
    assert np.allclose(pp.quat_wxyz_to_matrix(pp.matrix_to_quat_wxyz(r)), r)
    assert pp.rotation_error_deg(r, r) == pytest.approx(0.0, abs=1e-6)


def test_cube_faces_cover_the_sphere_and_unproject_back() -> None:
    faces = pp.cube_face_rotations()
    for f in faces:
        assert np.allclose(f @ f.T, np.eye(3))
        assert np.linalg.det(f) == pytest.approx(1.0)
    rng = np.random.default_rng(2)
    b = rng.normal(size=(3000, 3))
    b /= np.linalg.norm(b, axis=1, keepdims=True)
    face, pixels = pp.assign_cube_faces(b)
    assert sorted(set(face.tolist())) == list(range(6))
    for k, px in enumerate(pixels):
        assert np.all((px >= 0) & (px <= pp.CUBE_FACE_SIZE))
        c = pp.CUBE_FACE_SIZE / 2
        rays = np.column_stack([(px - c) / pp.CUBE_FACE_F, np.ones(len(px))])
        rays /= np.linalg.norm(rays, axis=1, keepdims=True)
        assert np.allclose(rays @ faces[k], b[face == k], atol=1e-12)


def test_threshold_conversions() -> None:
    assert pp.pinhole_threshold_px(0.22, 500.0) == pytest.approx(500 * math.tan(math.radians(0.22)))
    px = pp.equirect_threshold_px(0.22, 4096)
    assert px * 2 * math.pi / 4096 == pytest.approx(math.radians(0.22))


def test_pycolmap_equirectangular_matches_our_projection() -> None:
    pycolmap = pytest.importorskip("pycolmap")
    cam = pycolmap.Camera(model="EQUIRECTANGULAR", width=4096, height=2048, params=[4096.0, 2048.0])
    rng = np.random.default_rng(4)
    b = rng.normal(size=(100, 3))
    b /= np.linalg.norm(b, axis=1, keepdims=True)
    ours = pp.pixels_from_bearings_equirect(b, 4096, 2048)
    theirs = np.asarray(cam.img_from_cam(b))
    assert np.allclose(ours, theirs, atol=1e-6)
    thr = pp.equirect_threshold_px(0.22, 4096)
    assert cam.cam_from_img_threshold(thr) == pytest.approx(math.radians(0.22))


def test_poselib_reports_the_models_we_rely_on() -> None:
    poselib = pytest.importorskip("poselib")
    assert poselib.Camera("PINHOLE", [500, 500, 320, 240], 640, 480).model_name() == "PINHOLE"
    # The reason full-sphere sets go through the cube rig.
    assert poselib.Camera("SPHERICAL", [], 640, 480).model_name() == "NULL"


def test_table_reports_failures_and_missing_peers() -> None:
    m = pp.Method("x", "opencv", "X", "fixed", ("pinhole",))
    truth = {"a": {"rotation": np.eye(3), "centre": np.zeros(3)}}
    ok = {"status": "ok", "problem": "a", "rotation": np.eye(3).tolist(), "translation": [0.0, 0.0, 0.0],
          "times": [0.002, 0.001, 0.003]}
    bad = {"status": "failed", "problem": "b", "error": "boom"}
    row = pp.summarise(m, [ok, bad], truth, expected=3)
    assert row["solved"] == 1 and row["found"] == 1 and row["num_failures"] == 1 and row["missing"] == 1
    assert row["median_time_s"] == pytest.approx(0.002)
    gone = pp.summarise(m, [], truth, expected=1) | {"unavailable": "not installed"}
    report = {"sets": {"s": [row, gone, {"method": "y", "label": "Y", "mode": "fixed", "skipped": "why"}]}}
    table = pp.render_table(report)
    assert "1 failed, 1 crashed/missing: boom" in table
    assert "NOT RUN: not installed" in table
    assert "cannot run: why" in table


def test_opencv_fixed_mode_iteration_bound() -> None:
    conf = pp.largest_confidence_below_one()
    assert conf < 1.0
    # 5-point samples at 50% inliers need more than 1000: capped, so truly fixed.
    assert pp.opencv_iteration_bound(conf, 0.5, 5, 1000) == 1000
    # 4-point samples stop earlier: OpenCV's P3P cannot be held to 1000.
    assert 500 < pp.opencv_iteration_bound(conf, 0.5, 4, 1000) < 700


def test_sets_are_extended_not_regenerated_and_reports_are_json(tmp_path) -> None:
    import json

    logs: list[str] = []
    small = pp.SetSpec("sphere", 50, problems=2, seed=5)
    dirs = pp.ensure_set(tmp_path, small, logs.append)
    first = (dirs[0] / "points_in_world.npy").read_bytes()
    dirs = pp.ensure_set(tmp_path, pp.SetSpec("sphere", 50, problems=3, seed=5), logs.append)
    assert logs[-1].startswith("generating sphere-50: 1 problems")
    assert (dirs[0] / "points_in_world.npy").read_bytes() == first
    assert len(logs) == 2
    pp.ensure_set(tmp_path, pp.SetSpec("sphere", 50, problems=3, seed=5), logs.append)
    assert len(logs) == 2, "nothing to do the third time"
    truth = {str(d): pp.load_problem(d) for d in dirs}
    entry = {"status": "ok", "method": "x", "problem": str(dirs[0]), "rotation": np.eye(3).tolist(),
             "translation": [0.0, 0.0, 0.0], "times": [0.001]}
    m = pp.Method("x", "poselib", "X", "fixed", ("sphere",))
    row = pp.summarise(m, [entry], truth, expected=3)
    report = {"date": "d", "sets": {"sphere-50": [row]}, "raw": {"sphere-50": [entry], "other": []}}
    back = json.loads(pp.dump_report(report))
    assert back["raw"]["sphere-50"][0]["problem"] == "problem-00"
    assert back["raw"]["sphere-50"][0]["quaternion_wxyz"] == [1.0, 0.0, 0.0, 0.0]
    assert back["sets"]["sphere-50"][0]["solved"] == 1


def test_a_crashed_worker_is_reported(monkeypatch, tmp_path) -> None:
    import subprocess

    def segfault(cmd, **kwargs):
        # The worker wrote its header and one result, then died.
        out = cmd[cmd.index("--result-file") + 1]
        with open(out, "a", encoding="utf-8") as f:
            f.write('{"library": "pycolmap", "version": "x"}\n')
            f.write('{"status": "ok", "method": "pycolmap-fixed", "problem": "p"}\n')
        return subprocess.CompletedProcess(cmd, -11, "", "Segmentation fault\n")

    monkeypatch.setattr(pp.subprocess, "run", segfault)
    methods = [m for m in pp.all_methods() if m.library == "pycolmap"]
    header, lines = pp.run_library_worker("pycolmap", methods, tmp_path, pp.Settings(), seed=1)
    assert header["crash"] == "worker crashed (signal 11): Segmentation fault"
    assert [x["method"] for x in lines] == ["pycolmap-fixed"]


def test_accuracy_table_pairs_problems_and_counts_wins() -> None:
    def entry(method: str, problem: str, rot: float, pos_m: float) -> dict:
        return {"method": method, "problem": problem, "status": "ok", "rotation_error_deg": rot,
                "position_error_m": pos_m}
    raw = [entry("gucr-p3p-fixed", "p0", 0.001, 0.001), entry("poselib-fixed", "p0", 0.002, 0.0005),
           entry("gucr-p3p-fixed", "p1", 0.003, 0.001), entry("poselib-fixed", "p1", 0.002, 0.002),
           # A problem the peer failed is left out of the pairing.
           entry("gucr-p3p-fixed", "p2", 0.5, 0.5), {"method": "poselib-fixed", "problem": "p2", "status": "failed"}]
    table = pp.render_accuracy({"raw": {"pinhole-2000": raw}})
    row = [line for line in table.splitlines() if line.startswith("| pinhole-2000 | fixed")]
    assert len(row) == 1, table
    assert "poselib (2 problems)" in row[0]
    assert "0.0020 / 0.0020" in row[0]  # medians of rotation error
    assert row[0].rstrip().endswith("| 50%, 50% |"), row[0]
    assert pp.render_accuracy({"raw": {"pinhole-2000": raw[:1]}}) == ""
