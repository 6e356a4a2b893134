"""`gucr.Localiser` with the network-contract output layouts other than
`labels_then_xyz_nchw`: a direct pose (`pose_nc`) comes back as the network
gives it; world coordinates (`xyz_world_nchw`) are the scene coordinates, with
no labels."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import gucr

from gucr_py_city import city  # noqa: F401 (the session fixture)

from test_py_map import one_by_one_conv


def _pose_network(path: Path, values: list[float], num_labels: int, width: int, height: int) -> dict:
    """``pose = values + 0 * mean(image)``, ``[1, 7]``, and its ``pose_nc`` contract."""
    onnx = pytest.importorskip("onnx")
    from onnx import TensorProto, helper, numpy_helper

    graph = helper.make_graph(
        [
            helper.make_node("ReduceMean", ["image"], ["m4"], keepdims=1),
            helper.make_node("Reshape", ["m4", "shape"], ["m"]),
            helper.make_node("Mul", ["m", "zero"], ["z"]),
            helper.make_node("Add", ["constant", "z"], ["pose"]),
        ],
        "pose",
        [helper.make_tensor_value_info("image", TensorProto.FLOAT, [1, 3, height, width])],
        [helper.make_tensor_value_info("pose", TensorProto.FLOAT, [1, 7])],
        [
            numpy_helper.from_array(np.array([values], np.float32), "constant"),
            numpy_helper.from_array(np.zeros((1, 1), np.float32), "zero"),
            numpy_helper.from_array(np.array([1, 1], np.int64), "shape"),
        ],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 9
    onnx.save(model, str(path))
    contract = one_by_one_conv(path.with_suffix(".unused.onnx"), num_labels, width, height)
    contract.update(output_layout="pose_nc", output_name="pose")
    return contract


def test_a_direct_pose_network_gives_its_pose(city: Path, tmp_path: Path) -> None:
    pytest.importorskip("onnxruntime")
    m = gucr.Map.open(city / "city.gmap")
    # Centre, then an unnormalised camera_from_world quaternion (w, x, y, z).
    values = [12.5, -3.25, 1.75, 0.9, 0.3, -0.6, 0.3]
    contract = _pose_network(tmp_path / "pose.onnx", values, len(m.labels), 32, 16)
    gucr.Map.add_network(city / "city.gmap", tmp_path / "pose.onnx", contract, tmp_path / "pose.gmap")
    loc = gucr.Localiser(tmp_path / "pose.gmap", intra_threads=1)
    assert loc.layout == "pose_nc"
    ds = gucr.Dataset(city / "queries" / "track")
    r = loc.localise(ds.load_rgb(0))
    assert r.status == "ok" and r.layout == "pose_nc"
    np.testing.assert_allclose(r.pose.centre, np.array(values[:3], np.float32), atol=1e-9)
    q = np.array(values[3:], np.float64)
    want = gucr.Pose.from_quaternion(q / np.linalg.norm(q), np.zeros(3)).rotation
    np.testing.assert_allclose(r.pose.rotation, want, atol=1e-6)
    assert r.result.num_inliers == 0
    assert r.labels is None and r.probability is None
    assert r.scene_coordinates.shape == (0, 0, 3) and r.kept_pixels == 0
    with pytest.raises(ValueError, match="pose_nc"):
        gucr.Localiser(tmp_path / "pose.gmap", min_probability=0.5)


def test_world_coordinates_are_the_scene_coordinates(city: Path, tmp_path: Path) -> None:
    pytest.importorskip("onnxruntime")
    onnx = pytest.importorskip("onnx")
    from onnx import numpy_helper

    m = gucr.Map.open(city / "city.gmap")
    # A 1x1 convolution to 3 channels, zero weights, the point in the bias.
    contract = one_by_one_conv(tmp_path / "world.onnx", 0, 32, 16)
    point = np.array([4.0, -7.5, 2.25], np.float32)
    model = onnx.load(str(tmp_path / "world.onnx"))
    for init in model.graph.initializer:
        if init.name == "b":
            init.CopyFrom(numpy_helper.from_array(point, "b"))
        if init.name == "w":
            init.CopyFrom(numpy_helper.from_array(np.zeros((3, 3, 1, 1), np.float32), "w"))
    onnx.save(model, str(tmp_path / "world.onnx"))
    contract.update(output_layout="xyz_world_nchw", num_labels=len(m.labels))
    gucr.Map.add_network(city / "city.gmap", tmp_path / "world.onnx", contract, tmp_path / "world.gmap")
    loc = gucr.Localiser(tmp_path / "world.gmap", intra_threads=1)
    assert loc.layout == "xyz_world_nchw"
    r = loc.localise(gucr.Dataset(city / "queries" / "track").load_rgb(0))
    assert r.layout == "xyz_world_nchw" and r.labels is None and r.probability is None
    np.testing.assert_array_equal(r.scene_coordinates.reshape(-1, 3), np.broadcast_to(point, (16 * 32, 3)))
    # One point seen by every pixel determines no pose: a reason, not an exception.
    assert r.status == "failed" and r.reason


def test_a_mask_of_any_size_drops_its_pixels(city: Path, tmp_path: Path) -> None:
    pytest.importorskip("onnxruntime")
    m = gucr.Map.open(city / "city.gmap")
    contract = one_by_one_conv(tmp_path / "world.onnx", 0, 32, 16)
    contract.update(output_layout="xyz_world_nchw", num_labels=len(m.labels))
    gucr.Map.add_network(city / "city.gmap", tmp_path / "world.onnx", contract, tmp_path / "world.gmap")
    loc = gucr.Localiser(tmp_path / "world.gmap", intra_threads=1)
    image = gucr.Dataset(city / "queries" / "track").load_rgb(0)
    assert loc.localise(image).kept_pixels == 32 * 16
    # The left half masked, at 4x the output grid: a bool array, a uint8 array and a PNG agree.
    keep = np.ones((64, 128), bool)
    keep[:, :64] = False
    assert loc.localise(image, mask=keep).kept_pixels == 16 * 16
    assert loc.localise(image, mask=keep.astype(np.uint8) * 255).kept_pixels == 16 * 16
    from PIL import Image

    Image.fromarray(keep.astype(np.uint8) * 255).save(tmp_path / "mask.png")
    assert loc.localise(image, mask=tmp_path / "mask.png").kept_pixels == 16 * 16
    everything = loc.localise(image, mask=np.zeros((8, 8), bool))
    assert everything.kept_pixels == 0 and everything.status == "failed"
    with pytest.raises(ValueError, match="mask must have dtype bool or uint8"):
        loc.localise(image, mask=keep.astype(np.float32))
    with pytest.raises(ValueError, match="shape"):
        loc.localise(image, mask=np.ones((4, 4, 3), np.uint8))
    with pytest.raises(gucr.DatasetError, match="missing.png"):
        loc.localise(image, mask=tmp_path / "missing.png")
