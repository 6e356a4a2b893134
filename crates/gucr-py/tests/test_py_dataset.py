"""gucr.Dataset against the files `gucr synth` wrote, decoded independently
(OpenCV for the PNGs, the documented log16 depth code, the paper's bearing
formula for scene coordinates)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

import gucr

from gucr_py_city import city  # noqa: F401 (the session fixture)


def test_metadata_matches_the_json_files(city: Path) -> None:
    root = city / "database"
    ds = gucr.Dataset(root)
    poses = json.loads((root / "poses.json").read_text())
    frames = poses["frames"] if isinstance(poses, dict) else poses
    assert len(ds) == 6 == len(frames)
    assert ds.names == [f["name"] for f in frames]
    assert ds.camera.to_dict() == json.loads((root / "camera.json").read_text())
    assert ds.camera.kind == "equirectangular"
    labels = json.loads((root / "labels.json").read_text())
    labels = labels["labels"] if isinstance(labels, dict) else labels
    assert ds.labels.to_list() == labels
    assert ds.labels.names == [l["name"] for l in labels]
    assert ds.labels.classes == [l["class"] for l in labels]
    np.testing.assert_array_equal(ds.labels.is_instance, [l["is_instance"] for l in labels])
    assert ds.labels.is_instance.dtype == np.bool_
    assert [l.to_dict() for l in ds.labels] == labels
    assert ds.labels[len(labels) - 1].is_instance
    assert ds.info["frame_count"] == 6
    assert ds.index_of(ds.names[3]) == 3 and ds.index_of("no such frame") is None
    for i, f in enumerate(frames):
        pose = ds.camera_from_world(i)
        want = f["camera_from_world"]
        np.testing.assert_allclose(pose.translation, want["translation"], atol=1e-12)
        q = np.array(want["quaternion_wxyz"])
        got = pose.quaternion_wxyz
        assert min(np.abs(got - q).max(), np.abs(got + q).max()) < 1e-9
        np.testing.assert_allclose(
            ds.world_from_camera(i).matrix, np.linalg.inv(pose.matrix), atol=1e-9
        )


def test_images_match_an_independent_png_decoder(city: Path) -> None:
    root = city / "database"
    ds = gucr.Dataset(root)
    h, w = ds.camera.height, ds.camera.width
    for i in (0, len(ds) - 1):
        name = ds.names[i]
        rgb = ds.load_rgb(i)
        assert rgb.shape == (h, w, 3) and rgb.dtype == np.uint8
        bgr = cv2.imread(str(root / "images" / f"{name}.png"), cv2.IMREAD_UNCHANGED)
        np.testing.assert_array_equal(rgb, bgr[:, :, ::-1])
        labels = ds.load_labels(i)
        assert labels.shape == (h, w) and labels.dtype == np.uint16
        np.testing.assert_array_equal(
            labels, cv2.imread(str(root / "labels" / f"{name}.png"), cv2.IMREAD_UNCHANGED)
        )
        assert labels.max() < len(ds.labels)
    # Negative indices count from the end, as for a list.
    np.testing.assert_array_equal(ds.load_labels(-1), ds.load_labels(len(ds) - 1))


def test_depth_and_scene_coordinates_follow_the_documented_formulas(city: Path) -> None:
    root = city / "database"
    ds = gucr.Dataset(root)
    enc = ds.info["depth_encoding"]
    assert enc["type"] == "log16"
    lo, hi = enc["min_m"], enc["max_m"]
    cam = ds.camera
    h, w = cam.height, cam.width
    # The paper's equirectangular bearing of every pixel centre.
    cols, rows = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    lon = (cols / w - 0.5) * 2 * np.pi
    lat = (0.5 - rows / h) * np.pi
    bearing = np.stack(
        [np.cos(lat) * np.sin(lon), -np.sin(lat), np.cos(lat) * np.cos(lon)], axis=-1
    )
    for i in range(len(ds)):
        code = cv2.imread(str(root / "depth" / f"{ds.names[i]}.png"), cv2.IMREAD_UNCHANGED)
        want = np.where(code == 0, np.nan, lo * (hi / lo) ** ((code.astype(np.float64) - 1) / 65534))
        depth = ds.load_depth(i)
        assert depth.dtype == np.float32 and depth.shape == (h, w)
        np.testing.assert_allclose(depth, want, rtol=1e-6)
        sky = np.isnan(depth)
        assert 0 < sky.sum() < sky.size
        pose = ds.camera_from_world(i)
        sc = ds.load_scene_coordinates(i)
        assert sc.dtype == np.float32 and sc.shape == (h, w, 3)
        assert np.array_equal(np.isnan(sc).any(axis=-1), sky)
        world = pose.centre + (depth[..., None].astype(np.float64) * bearing) @ pose.rotation
        np.testing.assert_allclose(sc[~sky], world[~sky], atol=2e-3)


def test_point_cloud_and_its_absence(city: Path, tmp_path: Path) -> None:
    ds = gucr.Dataset(city / "database")
    cloud = ds.point_cloud()
    assert cloud is not None and len(cloud) > 1000
    assert cloud.positions.shape == (len(cloud), 3) and cloud.positions.dtype == np.float32
    assert cloud.colours.dtype == np.uint8 and cloud.labels.dtype == np.uint16
    assert cloud.labels.max() < len(ds.labels)
    # The map built from this dataset holds the same cloud.
    m = gucr.Map.open(city / "city.gmap")
    mc = m.point_cloud()
    assert mc is not None
    np.testing.assert_array_equal(mc.positions, cloud.positions)
    np.testing.assert_array_equal(mc.labels, cloud.labels)

    copy = tmp_path / "nocloud"
    shutil.copytree(city / "database", copy)
    info = json.loads((copy / "dataset.json").read_text())
    info["point_cloud"] = None
    (copy / "dataset.json").write_text(json.dumps(info))
    (copy / "points.ply").unlink()
    assert gucr.Dataset(copy).point_cloud() is None


def test_bad_datasets_raise_dataset_errors_naming_the_file(city: Path, tmp_path: Path) -> None:
    missing = tmp_path / "nothing-here"
    with pytest.raises(gucr.DatasetError, match="nothing-here"):
        gucr.Dataset(missing)
    copy = tmp_path / "broken"
    shutil.copytree(city / "database", copy)
    ds = gucr.Dataset(copy)
    name = ds.names[1]
    (copy / "images" / f"{name}.png").write_bytes(b"not a png at all")
    with pytest.raises(gucr.DatasetError, match=f"{name}.png"):
        ds.load_rgb(1)
    ds.load_rgb(0)  # the other frames still read
    (copy / "labels" / f"{name}.png").unlink()
    with pytest.raises(gucr.GucrError, match=f"labels/{name}.png"):
        ds.load_labels(1)
    # Opening checks every frame's files up front (the trainer reads them all).
    with pytest.raises(gucr.DatasetError, match=f"labels/{name}.png: missing label image of frame"):
        gucr.Dataset(copy)
    with pytest.raises(IndexError, match="frame index 6"):
        ds.load_depth(6)
    with pytest.raises(IndexError):
        ds.camera_from_world(-7)
    (copy / "camera.json").write_text("{ not json")
    with pytest.raises(gucr.DatasetError, match="camera.json"):
        gucr.Dataset(copy)
