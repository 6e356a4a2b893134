"""`gucr localise --oracle ... --mcap FILE` through the real binary: the log
is read back with the Python `mcap` package (schemas, encodings, topics,
message counts) and one `foxglove.PoseInFrame` is decoded with
`google.protobuf` from the descriptor embedded in the file."""

import json
import math
from pathlib import Path

import pytest
from mcap.reader import make_reader

from conftest import run

TOPICS = {
    "/pose/estimate": "foxglove.PoseInFrame",
    "/pose/ground_truth": "foxglove.PoseInFrame",
    "/tf": "foxglove.FrameTransform",
    "/points": "foxglove.PointCloud",
    "/camera/image": "foxglove.CompressedImage",
}


@pytest.fixture(scope="module")
def city(gucr, tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("mcap_city") / "D"
    run(gucr, "synth", "--preset", "tiny", "--seed", "7", "--out", d, "--quiet")
    run(gucr, "map", "build", d / "database", "--out", d / "city.gmap")
    return d


def message_class(schema):
    """The protobuf message class of an MCAP schema, from its FileDescriptorSet."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    fds = descriptor_pb2.FileDescriptorSet.FromString(schema.data)
    pool = descriptor_pool.DescriptorPool()
    for f in fds.file:
        pool.Add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))


def test_mcap_log_has_the_foxglove_schemas_and_a_message_per_query(gucr, city, tmp_path):
    out = tmp_path / "O"
    log = tmp_path / "run.mcap"
    run(gucr, "localise", "--oracle", "--map", city / "city.gmap", city / "queries" / "track",
        "--out", out, "--mcap", log, "--points-per-query", "300", "--quiet")
    records = [json.loads(line) for line in (out / "poses.jsonl").read_text().splitlines()]
    n = len(records)
    assert n == 12 and all(r["status"] == "ok" for r in records)
    counts = {t: 0 for t in TOPICS}
    first_pose = None
    with open(log, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics.message_count == 5 * n
        for schema, channel, message in reader.iter_messages():
            assert channel.topic in TOPICS, channel.topic
            assert schema.name == TOPICS[channel.topic]
            assert schema.encoding == "protobuf" and channel.message_encoding == "protobuf"
            counts[channel.topic] += 1
            if channel.topic == "/pose/estimate" and first_pose is None:
                first_pose = (schema, message)
            if channel.topic == "/points" and counts["/points"] == 1:
                cloud = message_class(schema).FromString(message.data)
                assert cloud.point_stride == 24 and cloud.frame_id == "world"
                assert [fl.name for fl in cloud.fields][:3] == ["x", "y", "z"]
                assert len(cloud.data) == 24 * records[0]["n_points"]
    assert counts == {t: n for t in TOPICS}
    # Log times are the query index in seconds; the estimate decodes to the
    # world_from_camera of poses.jsonl.
    schema, message = first_pose
    assert message.log_time == 0
    pose = message_class(schema).FromString(message.data)
    assert pose.frame_id == "world"
    want = records[0]["world_from_camera"]
    p = pose.pose.position
    assert [p.x, p.y, p.z] == pytest.approx(want["translation"], abs=1e-9)
    q = pose.pose.orientation
    w = want["quaternion_wxyz"]
    sign = 1.0 if q.w * w[0] >= 0 else -1.0
    assert [q.w, q.x, q.y, q.z] == pytest.approx([sign * v for v in w], abs=1e-9)
    assert math.isclose(q.w**2 + q.x**2 + q.y**2 + q.z**2, 1.0, rel_tol=1e-9)
