"""gucr.Map against the numpy-only reader (gucr.gmap) on files written by
`gucr map build`; corrupt files; adding a network."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import gucr

from gucr_py_city import city  # noqa: F401 (the session fixture)
from gucr import gmap


@pytest.mark.parametrize("name", ["city.gmap", "cuboids.gmap"])
def test_map_agrees_with_the_numpy_reader(city: Path, name: str) -> None:
    path = city / name
    m = gucr.Map.open(path)
    ref = gmap.read_gmap(path)
    assert m.labels.to_list() == ref.labels
    assert m.camera.to_dict() == ref.camera
    assert m.ransac == ref.ransac and m.provenance == ref.provenance
    np.testing.assert_array_equal(m.instance_labels, ref.instances["label"])
    assert m.instance_labels.dtype == np.uint16
    for ours, key in (
        (m.instance_mean, "mean"),
        (m.instance_unwhitening, "unwhitening"),
        (m.instance_whitening, "whitening"),
    ):
        assert ours.dtype == np.float64
        np.testing.assert_array_equal(ours, ref.instances[key])
    k = len(m.instance_labels)
    assert k == m.labels.num_instances and m.instance_unwhitening.shape == (k, 3, 3)
    np.testing.assert_allclose(
        m.instance_whitening @ m.instance_unwhitening, np.broadcast_to(np.eye(3), (k, 3, 3)), atol=1e-9
    )
    cloud = m.point_cloud()
    if ref.points is None:
        assert cloud is None
    else:
        assert cloud is not None
        np.testing.assert_array_equal(cloud.positions, ref.points["position"])
        np.testing.assert_array_equal(cloud.colours, ref.points["colour"])
        np.testing.assert_array_equal(cloud.labels, ref.points["label"])
    cuboids = m.cuboids()
    assert (cuboids is None) == (ref.cuboids is None)
    if cuboids is not None:
        for key in ("label", "centre", "half_extents", "yaw"):
            np.testing.assert_array_equal(cuboids[key], ref.cuboids[key])
    assert not m.has_network and m.network_contract is None and m.network_onnx() is None
    assert m.info()["instances"] == k


def test_missing_corrupt_and_truncated_maps(city: Path, tmp_path: Path) -> None:
    with pytest.raises(gucr.MapError, match="missing.gmap"):
        gucr.Map.open(tmp_path / "missing.gmap")
    data = bytearray((city / "city.gmap").read_bytes())
    bad = tmp_path / "flipped.gmap"
    data[len(data) // 2] ^= 0xFF
    bad.write_bytes(bytes(data))
    with pytest.raises(gucr.MapError, match=r"flipped\.gmap is corrupt"):
        gucr.Map.open(bad)
    short = tmp_path / "short.gmap"
    short.write_bytes((city / "city.gmap").read_bytes()[:5000])
    with pytest.raises(gucr.MapError, match=r"short\.gmap is truncated"):
        gucr.Map.open(short)
    other = tmp_path / "other.gmap"
    other.write_bytes(b"PK\x03\x04 a zip file, not a map" * 4)
    with pytest.raises(gucr.GucrError, match="not a .gmap map file"):
        gucr.Map.open(other)


def one_by_one_conv(path: Path, num_labels: int, width: int, height: int) -> dict:
    """A 1x1 convolution RGB -> L logits + 3 coordinates, and its contract."""
    onnx = pytest.importorskip("onnx")
    from onnx import TensorProto, helper, numpy_helper

    rng = np.random.default_rng(5)
    w = rng.normal(size=(num_labels + 3, 3, 1, 1)).astype(np.float32)
    b = np.zeros(num_labels + 3, np.float32)
    graph = helper.make_graph(
        [helper.make_node("Conv", ["image", "w", "b"], ["head"])],
        "conv1x1",
        [helper.make_tensor_value_info("image", TensorProto.FLOAT, [1, 3, height, width])],
        [helper.make_tensor_value_info("head", TensorProto.FLOAT, [1, num_labels + 3, height, width])],
        [numpy_helper.from_array(w, "w"), numpy_helper.from_array(b, "b")],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 9
    onnx.save(model, str(path))
    return {
        "input_width": width,
        "input_height": height,
        "channel_order": "rgb",
        "mean": [0.485, 0.456, 0.406],
        "std": [0.229, 0.224, 0.225],
        "resize": "area",
        "num_labels": num_labels,
        "output_layout": "labels_then_xyz_nchw",
        "output_stride": 1,
        "input_name": "image",
        "output_name": "head",
    }


def test_add_network_writes_a_map_that_both_readers_accept(city: Path, tmp_path: Path) -> None:
    pytest.importorskip("onnxruntime")
    m = gucr.Map.open(city / "city.gmap")
    onnx_path = tmp_path / "net.onnx"
    contract = one_by_one_conv(onnx_path, len(m.labels), 32, 16)
    out = tmp_path / "with_net.gmap"
    gucr.Map.add_network(city / "city.gmap", onnx_path, contract, out)
    n = gucr.Map.open(out)
    assert n.has_network and n.network_contract == contract
    assert n.network_onnx() == onnx_path.read_bytes()
    np.testing.assert_array_equal(n.instance_unwhitening, m.instance_unwhitening)
    np.testing.assert_array_equal(n.point_cloud().positions, m.point_cloud().positions)
    np.testing.assert_array_equal(n.cuboids()["yaw"], m.cuboids()["yaw"])
    assert n.provenance["network"]["onnx_bytes"] == onnx_path.stat().st_size
    ref = gmap.read_gmap(out)
    assert bytes(ref.network_onnx) == onnx_path.read_bytes()

    with pytest.raises(FileExistsError, match="overwrite=True"):
        gucr.Map.add_network(city / "city.gmap", onnx_path, contract, out)
    gucr.Map.add_network(city / "city.gmap", onnx_path, contract, out, overwrite=True)

    wrong = one_by_one_conv(tmp_path / "wrong.onnx", len(m.labels) + 1, 32, 16)
    with pytest.raises(gucr.MapError, match="labels"):
        gucr.Map.add_network(city / "city.gmap", tmp_path / "wrong.onnx", wrong, tmp_path / "x.gmap")
    # The ONNX model disagrees with the contract (other output channel count).
    with pytest.raises(gucr.ModelError):
        gucr.Map.add_network(city / "city.gmap", tmp_path / "wrong.onnx", contract, tmp_path / "y.gmap")
    with pytest.raises(ValueError, match="contract is invalid"):
        gucr.Map.add_network(city / "city.gmap", onnx_path, {"input_width": 3}, tmp_path / "z.gmap")
    assert not (tmp_path / "x.gmap").exists() and not (tmp_path / "y.gmap").exists()
