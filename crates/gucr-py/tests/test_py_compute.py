"""Step-2 bindings: pnp_ransac, unwhiten, statistics, cuboids, targets,
metrics, Map.build, synth and Localiser, checked against closed forms and
against what the `gucr` binary wrote."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import gucr

from gucr_py_city import city, run_gucr  # noqa: F401 (the session fixture)

from test_py_map import one_by_one_conv


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


def correspondences(seed: int, n: int = 400, outliers: float = 0.3):
    rng = np.random.default_rng(seed)
    pose = gucr.Pose.from_centre(random_rotation(rng), rng.uniform(-20, 20, 3))
    points = pose.centre + rng.normal(scale=15.0, size=(n, 3))  # all around: a panorama
    cam = pose.transform(points)
    bearings = cam / np.linalg.norm(cam, axis=1, keepdims=True)
    bad = rng.random(n) < outliers
    noise = rng.normal(size=(int(bad.sum()), 3))
    bearings[bad] = noise / np.linalg.norm(noise, axis=1, keepdims=True)
    return pose, points, bearings, ~bad


def test_pnp_ransac_recovers_a_known_pose() -> None:
    pose, points, bearings, good = correspondences(3)
    r = gucr.pnp_ransac(bearings=bearings, points=points, seed=1)
    assert r.pose.rotation_error_deg(pose) < 1e-3 and r.pose.position_error(pose) < 1e-3
    assert r.inliers.dtype == np.bool_ and r.inliers.shape == (len(points),)
    assert r.num_inliers == int(r.inliers.sum())
    assert np.array_equal(r.inliers, good) or (r.inliers != good).sum() <= 2
    assert 0 < r.iterations <= 1000 and r.quality["inlier_ratio"] == pytest.approx(r.num_inliers / len(points))
    # The same through pixels of a panorama camera, and with EPnP, no early stop.
    cam = gucr.Camera.equirectangular(2048, 1024)
    pixels = cam.project(bearings)
    r2 = gucr.pnp_ransac(pixels=pixels, camera=cam, points=points, solver="epnp", adaptive=False, max_iterations=300)
    assert r2.iterations == 300
    assert r2.pose.rotation_error_deg(pose) < 1e-3 and r2.pose.position_error(pose) < 1e-3
    # Seeded: equal seeds give equal answers.
    again = gucr.pnp_ransac(bearings=bearings, points=points, seed=1)
    np.testing.assert_array_equal(again.pose.matrix, r.pose.matrix)


def test_pnp_ransac_errors() -> None:
    pose, points, bearings, _ = correspondences(4, n=20)
    with pytest.raises(gucr.GeometryError, match="too few correspondences"):
        gucr.pnp_ransac(bearings=bearings[:2], points=points[:2])
    with pytest.raises(ValueError, match=r"bearings must have shape \(20, 3\)"):
        gucr.pnp_ransac(bearings=bearings[:5], points=points)
    with pytest.raises(ValueError, match="either bearings"):
        gucr.pnp_ransac(bearings=bearings, pixels=bearings[:, :2], points=points)
    with pytest.raises(ValueError, match="points"):
        gucr.pnp_ransac(bearings=bearings)
    with pytest.raises(ValueError, match="solver"):
        gucr.pnp_ransac(bearings=bearings, points=points, solver="dlt")
    with pytest.raises(gucr.GeometryError, match="threshold"):
        gucr.pnp_ransac(bearings=bearings, points=points, threshold_deg=-1.0)
    # Once a panic (clamp with min > max): now the typed option error.
    with pytest.raises(gucr.GeometryError, match=r"min_iterations.*100.*10"):
        gucr.pnp_ransac(bearings=bearings, points=points, max_iterations=10, min_iterations=100)
    nan = points.copy()
    nan[3, 1] = np.nan
    with pytest.raises(gucr.GeometryError, match="non-finite"):
        gucr.pnp_ransac(bearings=bearings, points=nan)


def test_unwhiten_is_the_papers_formula(city: Path) -> None:
    m = gucr.Map.open(city / "city.gmap")
    ds = gucr.Dataset(city / "database")
    labels = ds.load_labels(2)
    rng = np.random.default_rng(0)
    coords = rng.normal(size=labels.shape + (3,)).astype(np.float32)
    coords[0, 0] = np.nan
    got = gucr.unwhiten(labels, coords, m)
    assert got.shape == labels.shape + (3,) and got.dtype == np.float32
    index = {int(l): i for i, l in enumerate(m.instance_labels)}
    want = np.full(got.shape, np.nan)
    for (r, c), l in np.ndenumerate(labels):
        i = index.get(int(l))
        if i is not None and np.isfinite(coords[r, c]).all():
            want[r, c] = m.instance_unwhitening[i] @ coords[r, c].astype(np.float64) + m.instance_mean[i]
    assert np.isfinite(want).any()
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-4)
    # Whitening the true scene coordinates and unwhitening them gives them back.
    truth = ds.load_scene_coordinates(2)
    inst = np.isin(labels, m.instance_labels) & np.isfinite(truth).all(-1)
    white = np.zeros_like(truth)
    for l, i in index.items():
        sel = inst & (labels == l)
        white[sel] = (truth[sel] - m.instance_mean[i]) @ m.instance_whitening[i].T
    back = gucr.unwhiten(labels, white.astype(np.float32), (m.instance_labels, m.instance_mean, m.instance_unwhitening))
    np.testing.assert_allclose(back[inst], truth[inst], atol=1e-3)
    assert np.isnan(back[~inst]).all()
    with pytest.raises(ValueError, match="coords must have dtype float32"):
        gucr.unwhiten(labels, coords.astype(np.float64), m)
    with pytest.raises(ValueError, match=r"coords must have shape"):
        gucr.unwhiten(labels, coords[:-1], m)
    with pytest.raises(ValueError, match="labels must have dtype uint16"):
        gucr.unwhiten(labels.astype(np.int32), coords, m)
    with pytest.raises(ValueError, match="stats must be"):
        gucr.unwhiten(labels, coords, "city.gmap")


def test_instance_stats_and_cuboids_match_the_built_maps(city: Path) -> None:
    ds = gucr.Dataset(city / "database")
    cloud = ds.point_cloud()
    m = gucr.Map.open(city / "city.gmap")
    s = gucr.instance_stats(cloud.positions, cloud.labels, ds.labels)
    np.testing.assert_array_equal(s["label"], m.instance_labels)
    np.testing.assert_allclose(s["mean"], m.instance_mean, atol=1e-9)
    np.testing.assert_allclose(s["unwhitening"], m.instance_unwhitening, atol=1e-9)
    np.testing.assert_allclose(s["whitening"], m.instance_whitening, atol=1e-9)
    counts = np.bincount(cloud.labels, minlength=len(ds.labels))
    np.testing.assert_array_equal(s["point_count"], counts[s["label"]])
    np.testing.assert_allclose(s["mean"][0], cloud.positions[cloud.labels == s["label"][0]].astype(np.float64).mean(0), atol=1e-4)
    cub = gucr.fit_cuboids(cloud.positions, cloud.labels, ds.labels)
    ref = m.cuboids()
    for key in ("label", "centre", "half_extents", "yaw"):
        np.testing.assert_allclose(cub[key], ref[key], atol=1e-9)
    with pytest.raises(gucr.MapError, match="outlier"):
        gucr.fit_cuboids(cloud.positions, cloud.labels, ds.labels, outlier_fraction=0.7)


def test_project_targets_land_on_the_rendered_surfaces(city: Path) -> None:
    ds = gucr.Dataset(city / "database")
    cloud = ds.point_cloud()
    i = 1
    labels = ds.load_labels(i)
    t = gucr.project_targets(ds.camera, ds.camera_from_world(i), labels, cloud.positions, cloud.labels, ds.labels)
    coords, index = t["coords"], t["point_index"]
    has = index >= 0
    assert np.array_equal(has, np.isfinite(coords).all(-1))
    assert has.sum() == t["counts"]["target_pixels"] > 50
    # Each target is the point it names, with the pixel's label.
    np.testing.assert_array_equal(coords[has], cloud.positions[index[has]])
    np.testing.assert_array_equal(cloud.labels[index[has]], labels[has])
    assert ds.labels.is_instance[labels[has]].all()
    # And lies near the surface the renderer saw at that pixel: within about
    # a pixel's footprint (2 pi / W radians times the depth).
    truth = ds.load_scene_coordinates(i)
    depth = ds.load_depth(i)
    dist = np.linalg.norm(coords[has] - truth[has], axis=1)
    assert np.median(dist / depth[has]) < 2 * np.pi / ds.camera.width
    same = gucr.project_targets(ds.camera, ds.camera_from_world(i), labels, cloud.positions, cloud.labels, ds.labels.is_instance)
    np.testing.assert_array_equal(same["point_index"], index)
    with pytest.raises(ValueError, match=r"label_image must have shape \(64, 128\)"):
        gucr.project_targets(ds.camera, ds.camera_from_world(i), labels[:10], cloud.positions, cloud.labels, ds.labels)


def test_metrics_are_the_papers() -> None:
    truth = np.zeros((2, 3, 3))
    truth[1, 2] = np.nan  # no ground truth: left out
    pred = np.zeros((2, 3, 3))
    pred[0, :, 0] = [0.2, 0.7, 2.0]
    pred[1, 0, 0] = 5.0
    pred[1, 1] = np.nan  # no prediction: wrong
    s = gucr.metrics.scene_coordinate_metrics(pred, truth)
    assert s["n_pixels"] == 5
    assert s["pct_within_0_5m"] == pytest.approx(20.0)
    assert s["pct_within_1m"] == pytest.approx(40.0)
    assert s["pct_within_3m"] == pytest.approx(60.0)
    assert s["mean_dist_within_3m"] == pytest.approx((0.2 + 0.7 + 2.0) / 3)
    mask = np.array([[True, False, False], [True, True, True]])
    assert gucr.metrics.scene_coordinate_metrics(pred, truth, mask)["n_pixels"] == 3
    with pytest.raises(ValueError, match="same shape"):
        gucr.metrics.scene_coordinate_metrics(pred[:1], truth)

    rng = np.random.default_rng(7)
    truths = [gucr.Pose.from_centre(random_rotation(rng), rng.normal(size=3)) for _ in range(5)]
    shifts = [0.1, 0.2, 0.3, 0.4]
    estimates = [gucr.Pose.from_centre(t.rotation, t.centre + [s, 0, 0]) for t, s in zip(truths, shifts)] + [None]
    p = gucr.metrics.pose_metrics(estimates, truths)
    assert p["n_queries"] == 5 and p["n_failed"] == 1
    pos = [e.position_error(t) if e else np.inf for e, t in zip(estimates, truths)]
    assert p["median_position_error_m"] == pytest.approx(np.percentile(pos, 50))
    assert p["median_rotation_error_deg"] == pytest.approx(0.0, abs=1e-6)
    with pytest.raises(ValueError, match="4 entries but truths has 5"):
        gucr.metrics.pose_metrics(estimates[:4], truths)


def test_map_build_equals_gucr_map_build(city: Path, tmp_path: Path) -> None:
    for cuboids, name in ((False, "city.gmap"), (True, "cuboids.gmap")):
        built = gucr.Map.build(city / "database", tmp_path / name, cuboids=cuboids)
        ref = gucr.Map.open(city / name)
        assert built.path == tmp_path / name
        np.testing.assert_array_equal(built.instance_unwhitening, ref.instance_unwhitening)
        np.testing.assert_array_equal(built.instance_mean, ref.instance_mean)
        np.testing.assert_array_equal(built.cuboids()["centre"], ref.cuboids()["centre"])
        np.testing.assert_array_equal(built.point_cloud().positions, ref.point_cloud().positions)
        assert built.provenance["map_kind"] == ("cuboids" if cuboids else "point_cloud")
    lean = gucr.Map.build(city / "database", tmp_path / "lean.gmap", no_points=True)
    assert lean.point_cloud() is None
    with pytest.raises(FileExistsError):
        gucr.Map.build(city / "database", tmp_path / "lean.gmap")
    with pytest.raises(gucr.DatasetError, match="nowhere"):
        gucr.Map.build(tmp_path / "nowhere", tmp_path / "x.gmap")


def test_synth_writes_the_same_bytes_as_gucr_synth(city: Path, tmp_path: Path) -> None:
    summary = gucr.synth(tmp_path, preset="tiny", seed=11, database_frames=6, query_frames=2)
    assert [s["name"] for s in summary["sets"]] == ["database", "track", "missing", "othercam", "yaw"]
    for rel in ("database/poses.json", "database/labels.json", "queries/othercam/camera.json"):
        assert (tmp_path / rel).read_bytes() == (city / rel).read_bytes(), rel
    names = json.loads((tmp_path / "database/poses.json").read_text())["frames"]
    for f in names[:2]:
        for sub in ("images", "labels", "depth"):
            p = f"database/{sub}/{f['name']}.png"
            assert (tmp_path / p).read_bytes() == (city / p).read_bytes(), p
    with pytest.raises(FileExistsError, match="overwrite=True"):
        gucr.synth(tmp_path, preset="tiny", seed=11)
    gucr.synth(tmp_path, preset="tiny", seed=12, database_frames=3, query_frames=0, overwrite=True)
    assert len(gucr.Dataset(tmp_path / "database")) == 3
    with pytest.raises(ValueError, match="unknown preset"):
        gucr.synth(tmp_path / "y", preset="huge")


def constant_network(path: Path, num_labels: int, label: int, whitened, width: int, height: int) -> dict:
    """A network whose output ignores the image: `label` everywhere with
    whitened coordinates `whitened` (zero weights, the answer in the bias)."""
    onnx = pytest.importorskip("onnx")
    from onnx import numpy_helper

    contract = one_by_one_conv(path, num_labels, width, height)
    model = onnx.load(str(path))
    bias = np.full(num_labels + 3, -10.0, np.float32)
    bias[label] = 10.0
    bias[num_labels:] = whitened
    for init in model.graph.initializer:
        if init.name == "w":
            init.CopyFrom(numpy_helper.from_array(np.zeros((num_labels + 3, 3, 1, 1), np.float32), "w"))
        if init.name == "b":
            init.CopyFrom(numpy_helper.from_array(bias, "b"))
    onnx.save(model, str(path))
    return contract


def test_localiser_runs_the_network_and_unwhitens(city: Path, tmp_path: Path) -> None:
    pytest.importorskip("onnxruntime")
    m = gucr.Map.open(city / "city.gmap")
    label = int(m.instance_labels[3])
    c = np.array([0.5, -0.25, 1.0], np.float32)
    contract = constant_network(tmp_path / "const.onnx", len(m.labels), label, c, 32, 16)
    gucr.Map.add_network(city / "city.gmap", tmp_path / "const.onnx", contract, tmp_path / "net.gmap")
    loc = gucr.Localiser(tmp_path / "net.gmap", intra_threads=1)
    assert loc.map_camera == m.camera
    ds = gucr.Dataset(city / "queries" / "track")
    image_path = str(Path(ds.root) / "images" / f"{ds.names[0]}.png")
    r = loc.localise(image_path)
    assert r.labels.shape == (16, 32) and (r.labels == label).all()
    assert r.probability.dtype == np.float32 and (r.probability > 0.99).all()
    want = m.instance_unwhitening[3] @ c.astype(np.float64) + m.instance_mean[3]
    np.testing.assert_allclose(r.scene_coordinates.reshape(-1, 3), np.broadcast_to(want, (16 * 32, 3)), atol=1e-4)
    # Every pixel predicts one point: no pose, a reason instead of an exception.
    assert r.status == "failed" and r.pose is None and r.reason
    assert r.output_camera == gucr.Camera.equirectangular(32, 16)
    assert r.timings["inference_secs"] >= 0
    # The decoded array and the encoded bytes give the same answer.
    for image in (ds.load_rgb(0), Path(image_path).read_bytes()):
        other = loc.localise(image)
        np.testing.assert_array_equal(other.scene_coordinates, r.scene_coordinates)
    with pytest.raises(ValueError, match="image must have dtype uint8"):
        loc.localise(ds.load_rgb(0).astype(np.float32))
    with pytest.raises(gucr.ModelError, match="missing.png"):
        loc.localise(tmp_path / "missing.png")
    with pytest.raises(gucr.ModelError, match="no network"):
        gucr.Localiser(city / "city.gmap")


def test_cuboid_targets_agree_with_the_gucr_targets_dataset(city: Path, tmp_path: Path) -> None:
    # `gucr targets` writes a dataset whose depth is the cuboid ray cast; the
    # binding returns the same targets in memory, on each pixel's own cuboid.
    out = tmp_path / "cuboid_targets"
    run_gucr("targets", city / "database", "--map", city / "cuboids.gmap", "--out", out, "--quiet")
    ds, made = gucr.Dataset(city / "database"), gucr.Dataset(out)
    cmap = gucr.Map.open(city / "cuboids.gmap")
    cub = cmap.cuboids()
    i = 2
    labels = ds.load_labels(i)
    pose = ds.camera_from_world(i)
    t = gucr.cuboid_targets(ds.camera, pose, labels, cmap)
    same = gucr.cuboid_targets(ds.camera, pose, labels, cub)
    np.testing.assert_array_equal(same["coords"], t["coords"])
    coords, depth = t["coords"], t["depth"]
    has = np.isfinite(depth)
    assert np.array_equal(has, np.isfinite(coords).all(-1))
    assert has.sum() == t["hits"] > 100
    assert t["hits"] <= t["pixels_with_cuboid"]
    assert np.isin(labels[has], cub["label"]).all()
    # Depth is the distance from the camera centre to the target.
    np.testing.assert_allclose(np.linalg.norm(coords[has] - pose.centre, axis=1), depth[has], rtol=1e-5)
    # On the surface of the pixel's own cuboid (in its yawed frame).
    assert (np.diff(cub["label"].astype(int)) > 0).all()
    k = np.searchsorted(cub["label"], labels[has])
    assert np.array_equal(cub["label"][k], labels[has])
    d = coords[has].astype(np.float64) - cub["centre"][k]
    c, s = np.cos(cub["yaw"][k]), np.sin(cub["yaw"][k])
    local = np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1], d[:, 2]], axis=1)
    gap = np.abs(np.abs(local) - cub["half_extents"][k])
    assert (np.abs(local) <= cub["half_extents"][k] + 1e-3).all()
    assert (gap.min(axis=1) < 1e-3).all()
    # The dataset stores the same targets (up to its 16-bit log depth).
    stored = made.load_scene_coordinates(i)
    assert np.array_equal(np.isfinite(stored).all(-1), has)
    err = np.linalg.norm(stored[has] - coords[has], axis=1)
    assert (err <= 2e-4 * depth[has] + 1e-3).all()
    with pytest.raises(ValueError, match="half_extents"):
        gucr.cuboid_targets(ds.camera, pose, labels, {"label": cub["label"], "centre": cub["centre"]})
