"""COLMAP interoperability through the real binary, with pycolmap as the peer
(it was an ignored Rust test that needed GUCR_PYCOLMAP_PYTHON; .venv has
pycolmap, so it runs in ``make test``).

``gucr export`` writes a synthetic city's database as a COLMAP model (binary
and text); pycolmap reads it, and its EQUIRECTANGULAR camera projects every
track point onto the keypoint gucr computed for it; pycolmap writes the model
back, and ``gucr import`` reads that with the same poses and label table."""

import json
import shutil

import numpy as np
import pytest

from conftest import run

pycolmap = pytest.importorskip("pycolmap")


def matrix_from_wxyz(q):
    w, x, y, z = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def poses_of(dataset):
    frames = json.loads((dataset / "poses.json").read_text())["frames"]
    return {
        f["name"]: (matrix_from_wxyz(f["camera_from_world"]["quaternion_wxyz"]), np.array(f["camera_from_world"]["translation"]))
        for f in frames
    }


def cam_from_world(image):
    pose = image.cam_from_world() if callable(image.cam_from_world) else image.cam_from_world
    return pose


@pytest.fixture(scope="module")
def city(gucr, tmp_path_factory):
    root = tmp_path_factory.mktemp("colmap_peer")
    run(gucr, "synth", "--preset", "tiny", "--seed", "5", "--database-frames", "6", "--query-frames", "2", "--out", root / "D", "--quiet")
    return root


@pytest.mark.parametrize("fmt", ["colmap-binary", "colmap-text"])
def test_pycolmap_reads_and_writes_back_what_gucr_exports(gucr, city, fmt):
    db = city / "D" / "database"
    want = poses_of(db)
    out = city / fmt
    run(gucr, "export", db, "--format", fmt, "--out", out)
    r = pycolmap.Reconstruction(str(out / "sparse" / "0"))

    assert len(r.images) == len(want)
    camera = json.loads((db / "camera.json").read_text())
    for cam in r.cameras.values():
        assert cam.model.name == "EQUIRECTANGULAR"
        assert (cam.width, cam.height) == (camera["width"], camera["height"])
    for image in r.images.values():
        name = image.name.rsplit("/", 1)[-1].rsplit(".", 1)[0]
        rot, trans = want[name]
        pose = cam_from_world(image)
        np.testing.assert_allclose(pose.rotation.matrix(), rot, atol=1e-12)
        np.testing.assert_allclose(pose.translation, trans, atol=1e-9)

    # COLMAP's EQUIRECTANGULAR projection of each track point lands on the
    # keypoint gucr computed with its own camera model.
    worst, count = 0.0, 0
    for point in r.points3D.values():
        for el in point.track.elements:
            image = r.images[el.image_id]
            cam = r.cameras[image.camera_id]
            xy = cam.img_from_cam(cam_from_world(image) * point.xyz)
            if xy is None:
                continue
            keypoint = image.points2D[el.point2D_idx].xy
            worst = max(worst, float(np.abs(np.asarray(xy) - keypoint).max()))
            count += 1
    assert count > 200, count
    print(f"{count} projections, worst {worst:.2e} px")
    assert worst < 1e-9, worst

    # pycolmap writes the model back; gucr imports it with the same poses.
    back = city / f"{fmt}-back" / "sparse" / "0"
    back.mkdir(parents=True)
    if fmt == "colmap-binary":
        r.write_binary(str(back))
    else:
        r.write_text(str(back))
    imported = city / f"{fmt}-imported"
    run(
        gucr, "import", back, "--images", out / "images", "--labels", out / "labels",
        "--label-table", out / "labels.json", "--out", imported,
    )
    got = poses_of(imported)
    assert got.keys() == want.keys()
    for name, (rot, trans) in want.items():
        np.testing.assert_allclose(got[name][0], rot, atol=1e-9)
        np.testing.assert_allclose(got[name][1], trans, atol=1e-9)
    assert json.loads((imported / "labels.json").read_text()) == json.loads((db / "labels.json").read_text())
    assert json.loads((imported / "camera.json").read_text()) == camera
    shutil.rmtree(imported)
