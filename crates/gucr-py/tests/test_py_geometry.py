"""gucr.Camera and gucr.Pose against closed-form numpy."""

from __future__ import annotations

import numpy as np
import pytest

import gucr


def paper_bearings(pixels: np.ndarray, w: int, h: int) -> np.ndarray:
    lon = (pixels[:, 0] / w - 0.5) * 2 * np.pi
    lat = (0.5 - pixels[:, 1] / h) * np.pi
    return np.stack([np.cos(lat) * np.sin(lon), -np.sin(lat), np.cos(lat) * np.cos(lon)], -1)


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


def test_equirectangular_bearings_are_the_papers_formula() -> None:
    rng = np.random.default_rng(1)
    cam = gucr.Camera.equirectangular(96, 48)
    assert (cam.width, cam.height, cam.kind, cam.intrinsics) == (96, 48, "equirectangular", None)
    px = rng.uniform([0, 0], [96, 48], size=(500, 2))
    b = cam.bearings(px)
    assert b.shape == (500, 3) and b.dtype == np.float64
    np.testing.assert_allclose(b, paper_bearings(px, 96, 48), atol=1e-12)
    np.testing.assert_allclose(cam.project(b), px, atol=1e-9)
    img = cam.bearing_image()
    assert img.shape == (48, 96, 3)
    cols, rows = np.meshgrid(np.arange(96) + 0.5, np.arange(48) + 0.5)
    centres = np.stack([cols.ravel(), rows.ravel()], -1)
    np.testing.assert_allclose(img.reshape(-1, 3), paper_bearings(centres, 96, 48), atol=1e-12)
    # Lists and float32 arrays are accepted too, and give the same answer.
    np.testing.assert_allclose(cam.bearings(px.astype(np.float32)), cam.bearings(px.astype(np.float32).astype(np.float64)))
    np.testing.assert_allclose(cam.bearings([[48.0, 24.0]]), [[0.0, 0.0, 1.0]], atol=1e-12)
    # A non-contiguous view is read correctly.
    both = np.concatenate([px, px], axis=1)[:, ::2]
    np.testing.assert_allclose(cam.bearings(both), cam.bearings(np.ascontiguousarray(both)))


def test_pinhole_bearings_and_projection() -> None:
    cam = gucr.Camera.pinhole(64, 48, fx=50.0, fy=40.0, cx=32.0, cy=24.0)
    assert cam.kind == "pinhole" and cam.intrinsics == (50.0, 40.0, 32.0, 24.0)
    px = np.array([[0.5, 0.5], [32.0, 24.0], [60.0, 10.0]])
    ray = np.stack([(px[:, 0] - 32) / 50, (px[:, 1] - 24) / 40, np.ones(3)], -1)
    np.testing.assert_allclose(cam.bearings(px), ray / np.linalg.norm(ray, axis=1, keepdims=True), atol=1e-12)
    back = cam.project(np.array([[0.1, 0.2, 1.0], [0.0, 0.0, -1.0]]))
    np.testing.assert_allclose(back[0], [32 + 5.0, 24 + 8.0], atol=1e-12)
    assert np.isnan(back[1]).all()  # behind the camera
    assert cam == gucr.Camera.pinhole(64, 48, 50.0, 40.0, 32.0, 24.0)
    assert cam.resized(32, 24).intrinsics == (25.0, 20.0, 16.0, 12.0)
    with pytest.raises(gucr.GeometryError, match="focal"):
        gucr.Camera.pinhole(64, 48, fx=-1.0, fy=40.0, cx=32.0, cy=24.0)
    with pytest.raises(gucr.GeometryError, match="empty"):
        gucr.Camera.equirectangular(0, 10)


def test_wrong_shapes_and_dtypes_name_the_argument() -> None:
    cam = gucr.Camera.equirectangular(8, 4)
    with pytest.raises(ValueError, match=r"pixels must have shape \(N, 2\), got shape \(3, 3\)"):
        cam.bearings(np.zeros((3, 3)))
    with pytest.raises(ValueError, match=r"bearings must have shape \(N, 3\)"):
        cam.project(np.zeros(3))
    with pytest.raises(ValueError, match="pixels must be a real-valued array"):
        cam.bearings(np.array([["a", "b"]]))
    with pytest.raises(ValueError, match="rotation must have shape"):
        gucr.Pose(np.eye(4), np.zeros(3))
    with pytest.raises(ValueError, match="rotation matrix"):
        gucr.Pose(np.diag([1.0, 1.0, -1.0]), np.zeros(3))
    with pytest.raises(ValueError, match="translation must be finite"):
        gucr.Pose(np.eye(3), [0.0, np.nan, 0.0])
    with pytest.raises(ValueError, match="labels must have dtype uint16"):
        gucr.PointCloud(np.zeros((2, 3)), np.zeros(2, dtype=np.int64))
    with pytest.raises(ValueError, match=r"colours must have shape \(2, 3\)"):
        gucr.PointCloud(np.zeros((2, 3)), np.zeros(2, dtype=np.uint16), np.zeros((3, 3), np.uint8))


def test_pose_algebra() -> None:
    rng = np.random.default_rng(2)
    r = random_rotation(rng)
    t = rng.normal(size=3)
    pose = gucr.Pose(r, t)
    np.testing.assert_allclose(pose.rotation, r, atol=1e-12)
    np.testing.assert_allclose(pose.translation, t)
    np.testing.assert_allclose(pose.centre, -r.T @ t, atol=1e-12)
    inv = pose.inverse()
    np.testing.assert_allclose(inv.translation, pose.centre, atol=1e-12)
    np.testing.assert_allclose((pose @ inv).matrix, np.eye(4), atol=1e-12)
    q = pose.quaternion_wxyz
    assert abs(np.linalg.norm(q) - 1) < 1e-12
    again = gucr.Pose.from_quaternion(2.0 * q, t)  # normalised
    np.testing.assert_allclose(again.rotation, r, atol=1e-12)
    pts = rng.normal(size=(10, 3))
    np.testing.assert_allclose(pose.transform(pts), pts @ r.T + t, atol=1e-12)
    np.testing.assert_allclose(pose.transform(pts[0]), r @ pts[0] + t, atol=1e-12)
    np.testing.assert_allclose(gucr.Pose.from_centre(r, [1.0, 2.0, 3.0]).centre, [1, 2, 3], atol=1e-12)
    # Errors: a 10 degree turn about the camera's y axis and a 2 m shift.
    a = np.radians(10.0)
    turn = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    other = gucr.Pose.from_centre(turn @ r, pose.centre + [0.0, 2.0, 0.0])
    assert abs(pose.rotation_error_deg(other) - 10.0) < 1e-9
    assert abs(pose.position_error(other) - 2.0) < 1e-12
    assert "Pose(quaternion_wxyz=" in repr(pose)
    assert pose.to_dict()["translation"] == pytest.approx(list(t))
    with pytest.raises(ValueError, match="non-zero"):
        gucr.Pose.from_quaternion([0, 0, 0, 0], t)


def test_a_camera_too_large_to_allocate_is_refused_not_aborted() -> None:
    # 60000 x 30000 bearings are 43 GB: the resource policy refuses the
    # camera before bearing_image could abort the interpreter.
    with pytest.raises(gucr.GeometryError, match="GUCR_MAX_IMAGE_SIDE"):
        gucr.Camera.equirectangular(60000, 30000)
    with pytest.raises(gucr.GeometryError, match="GUCR_MAX_IMAGE_PIXELS"):
        gucr.Camera.equirectangular(30000, 15000)
    with pytest.raises(gucr.GeometryError, match="GUCR_MAX_IMAGE_SIDE"):
        gucr.Camera.pinhole(1, 4_000_000_000, 1.0, 1.0, 0.5, 0.5)
    assert gucr.Camera.equirectangular(16384, 8192).width == 16384
