"""The numpy reader of ``.gmap`` files against files written by the Rust code.

The fixture comes from the Rust example ``write_gmap_fixture`` (run with
``cargo run -q -p gucr-core --example write_gmap_fixture -- PATH``), which
writes ``PATH`` and ``PATH.expected.json`` with what the map holds. Set
``GUCR_GMAP_FIXTURE=PATH`` to use a file written beforehand (both files must
exist); otherwise this test runs cargo itself from the repository root.
"""

from __future__ import annotations

import importlib.util
import json
import os
import shutil
import struct
import subprocess
import sys
import zlib
from pathlib import Path

import numpy as np
import pytest

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[2]

# Load the module from its file, so the test needs neither an installed
# package nor the compiled extension.
_spec = importlib.util.spec_from_file_location(
    "gucr_gmap", HERE.parent / "python" / "gucr" / "gmap.py"
)
assert _spec is not None and _spec.loader is not None
gmap = importlib.util.module_from_spec(_spec)
sys.modules["gucr_gmap"] = gmap
_spec.loader.exec_module(gmap)


@pytest.fixture(scope="module")
def fixture(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    given = os.environ.get("GUCR_GMAP_FIXTURE")
    if given:
        path = Path(given)
    else:
        cargo = shutil.which("cargo")
        if cargo is None:
            pytest.skip("cargo is not on PATH and GUCR_GMAP_FIXTURE is not set")
        path = tmp_path_factory.mktemp("gmap") / "fixture.gmap"
        subprocess.run(
            [
                cargo,
                "run",
                "-q",
                "-p",
                "gucr-core",
                "--example",
                "write_gmap_fixture",
                "--",
                str(path),
            ],
            cwd=REPO,
            check=True,
        )
    expected = json.loads(Path(f"{path}.expected.json").read_text())
    return path, expected


def test_reads_everything_the_rust_writer_wrote(fixture: tuple[Path, dict]) -> None:
    path, want = fixture
    m = gmap.read_gmap(path)
    assert m.format_version == want["format_version"] == gmap.FORMAT_VERSION
    assert m.writer.startswith("gucr-core ")
    assert m.labels == want["labels"]["labels"]
    assert m.camera == want["camera"]
    assert m.input["width"] == want["input"]["width"]
    np.testing.assert_array_equal(np.float32(m.input["mean"]), np.float32(want["input"]["mean"]))
    assert m.ransac == want["ransac"]
    assert m.provenance == want["provenance"]

    inst = m.instances
    np.testing.assert_array_equal(
        inst["label"], np.array(want["instances"]["label"], dtype=np.uint16)
    )
    for key in ("mean", "unwhitening", "whitening"):
        np.testing.assert_array_equal(inst[key], np.array(want["instances"][key], dtype=np.float64))
    # Row-major matrices: W_l^-1 W_l = I for every instance.
    eye = np.broadcast_to(np.eye(3), inst["whitening"].shape)
    np.testing.assert_allclose(inst["whitening"] @ inst["unwhitening"], eye, atol=1e-9)

    assert m.cuboids is not None
    for key, dtype in (
        ("label", np.uint16),
        ("centre", np.float64),
        ("half_extents", np.float64),
        ("yaw", np.float64),
    ):
        np.testing.assert_array_equal(m.cuboids[key], np.array(want["cuboids"][key], dtype=dtype))

    assert m.points is not None
    np.testing.assert_array_equal(
        m.points["position"], np.array(want["points"]["position"], dtype=np.float32)
    )
    np.testing.assert_array_equal(
        m.points["colour"], np.array(want["points"]["colour"], dtype=np.uint8)
    )
    np.testing.assert_array_equal(
        m.points["label"], np.array(want["points"]["label"], dtype=np.uint16)
    )
    assert m.points["position"].dtype == np.dtype("<f4") and m.points["position"].shape[1] == 3

    assert m.network_onnx is not None and bytes(m.network_onnx) == bytes(want["network_onnx"])
    assert [s["name"] for s in want["sections"]] == list(m.sections)
    for s in want["sections"]:
        got = m.sections[s["name"]]
        assert (got.dtype, list(got.shape), got.offset, got.length, got.crc32) == (
            s["dtype"],
            s["shape"],
            s["offset"],
            s["length"],
            s["crc32"],
        )
        assert got.offset % 64 == 0
    np.testing.assert_array_equal(m.array("points.label"), m.points["label"])
    assert m.json("camera") == m.camera


def test_arrays_are_read_only_views(fixture: tuple[Path, dict]) -> None:
    m = gmap.read_gmap(fixture[0])
    for arr in (m.points["position"], m.instances["whitening"], m.cuboids["yaw"]):
        assert not arr.flags.owndata
        assert not arr.flags.writeable


def test_unwhitening_matches_the_paper(fixture: tuple[Path, dict]) -> None:
    """S = W_l C + M_l maps the whitened points of an instance back onto them."""
    m = gmap.read_gmap(fixture[0])
    inst, pts = m.instances, m.points
    for i, label in enumerate(inst["label"]):
        s = pts["position"][pts["label"] == label].astype(np.float64)
        c = (s - inst["mean"][i]) @ inst["whitening"][i].T
        np.testing.assert_allclose(c.mean(axis=0), 0.0, atol=1e-6)
        np.testing.assert_allclose(np.cov(c.T, bias=True), np.eye(3), atol=1e-6)
        np.testing.assert_allclose(c @ inst["unwhitening"][i].T + inst["mean"][i], s, atol=1e-6)


def _damaged(data: bytes, at: int) -> bytes:
    b = bytearray(data)
    b[at] ^= 0x10
    return bytes(b)


def test_flipped_bytes_name_their_section(fixture: tuple[Path, dict]) -> None:
    data = fixture[0].read_bytes()
    m = gmap.from_bytes(data)
    for s in m.sections.values():
        if s.length == 0:
            continue
        with pytest.raises(gmap.CorruptError) as err:
            gmap.from_bytes(_damaged(data, s.offset + s.length // 2), name="damaged.gmap")
        assert err.value.section == s.name
        assert "damaged.gmap" in str(err.value) and "gucr map build" in str(err.value)
    for at, section in ((20, "header"), (70, "manifest")):
        with pytest.raises(gmap.CorruptError) as err:
            gmap.from_bytes(_damaged(data, at))
        assert err.value.section == section


def test_truncated_files_name_the_first_missing_section(fixture: tuple[Path, dict]) -> None:
    data = fixture[0].read_bytes()
    s = gmap.from_bytes(data).sections["points.position"]
    with pytest.raises(gmap.TruncatedError) as err:
        gmap.from_bytes(data[: s.offset + 10])
    assert err.value.section == "points.position"
    with pytest.raises(gmap.TruncatedError) as err:
        gmap.from_bytes(data[:30])
    assert err.value.section == "header"


def test_wrong_magic_and_future_versions(fixture: tuple[Path, dict], tmp_path: Path) -> None:
    data = fixture[0].read_bytes()
    png = tmp_path / "picture.png"
    png.write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(100))
    with pytest.raises(gmap.GMapError, match="not a .gmap"):
        gmap.read_gmap(png)
    empty = tmp_path / "empty.gmap"
    empty.write_bytes(b"")
    with pytest.raises(gmap.GMapError, match="empty"):
        gmap.read_gmap(empty)
    with pytest.raises(gmap.GMapError, match="cannot open"):
        gmap.read_gmap(tmp_path / "missing.gmap")
    future = bytearray(data)
    struct.pack_into("<I", future, 8, gmap.FORMAT_VERSION + 1)
    struct.pack_into("<I", future, 44, zlib.crc32(bytes(future[:44])))
    with pytest.raises(gmap.UnsupportedVersionError, match="update gucr"):
        gmap.from_bytes(bytes(future))
