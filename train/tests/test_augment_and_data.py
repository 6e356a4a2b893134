"""Roll augmentation is a yaw rotation consistent with the targets; the cache holds what it says."""

import math

import numpy as np
import pytest
import torch

from gucr_train.augment import colour_jitter, roll_batch
from gucr_train.data import (
    DataError,
    area_resize,
    centre_indices,
    equirect_bearings,
    load_cache,
    matrix_to_quaternion,
    quaternion_to_matrix,
)


def _random_pose(seed):
    rng = np.random.default_rng(seed)
    q = rng.normal(size=4)
    return quaternion_to_matrix(q / np.linalg.norm(q)), rng.normal(size=3) * 5


def test_rolled_targets_project_onto_the_rolled_pixels_bearings():
    h, w, stride = 8, 16, 4
    bearings = torch.from_numpy(equirect_bearings(w, h)).double()
    r, t = _random_pose(1)
    r, t = torch.from_numpy(r), torch.from_numpy(t)
    depth = torch.linspace(2, 30, h * w, dtype=torch.float64).reshape(h, w)
    # World points seen along each pixel's bearing: X = R^T (d b - t).
    scene = torch.einsum("ji,hwj->hwi", r, depth[..., None] * bearings - t)
    batch = {
        "image": torch.arange(3 * h * stride * w * stride, dtype=torch.float64).reshape(1, 3, h * stride, w * stride),
        "labels": torch.arange(h * w).reshape(1, h, w),
        "scene": scene[None],
        "local": scene[None] * 2,
        "rotation": r[None],
        "translation": t[None],
    }
    for k in (1, 5, 11):
        out = roll_batch(batch, [k], stride)
        cam = torch.einsum("ij,hwj->hwi", out["rotation"][0], out["scene"][0]) + out["translation"][0]
        assert torch.allclose(torch.nn.functional.normalize(cam, dim=-1), bearings, atol=1e-9)
        # Targets are world-frame: values unchanged, only moved with the pixels.
        assert torch.equal(out["scene"][0][:, k], scene[:, 0])
        assert torch.equal(out["labels"][0][:, k], batch["labels"][0][:, 0])
        assert torch.equal(out["image"][0][..., k * stride], batch["image"][0][..., 0])
        # The camera centre does not move.
        c0 = -r.T @ t
        c1 = -out["rotation"][0].T @ out["translation"][0]
        assert torch.allclose(c0, c1, atol=1e-9)


def test_colour_jitter_is_seeded_and_stays_in_range():
    img = torch.rand(2, 3, 4, 8, generator=torch.Generator().manual_seed(0))
    a = colour_jitter(img, 0.4, torch.Generator().manual_seed(5))
    b = colour_jitter(img, 0.4, torch.Generator().manual_seed(5))
    assert torch.equal(a, b) and a.min() >= 0 and a.max() <= 1 and not torch.equal(a, img)
    assert torch.equal(colour_jitter(img, 0.0, torch.Generator()), img)


def test_area_resize_averages_blocks_and_fractions():
    img = np.arange(16, dtype=np.uint8).reshape(4, 4, 1)
    assert area_resize(img, 2, 2)[..., 0].tolist() == [[2.5, 4.5], [10.5, 12.5]]
    third = area_resize(np.ones((3, 3, 1)), 2, 2)
    assert np.allclose(third, 1.0)


def test_centre_indices_follow_gucrs_truth_at_output():
    assert centre_indices(512, 64).tolist()[:3] == [4, 12, 20]
    assert centre_indices(10, 10).tolist() == list(range(10))


def test_quaternion_round_trip():
    r, _ = _random_pose(3)
    assert np.allclose(quaternion_to_matrix(matrix_to_quaternion(r)), r, atol=1e-12)


def test_cache_local_coordinates_unwhiten_to_the_scene_coordinates(tiny_cache):
    z = load_cache(tiny_cache, 64, 32, 4)
    assert z["rgb"].shape[1:] == (32, 64, 3) and z["labels"].shape[1:] == (8, 16)
    local, scene, labels = z["local"], z["scene"], z["labels"]
    ok = np.isfinite(local).all(-1)
    assert ok.mean() > 0.05
    k = np.full(int(z["num_labels"]), -1)
    k[z["instance_labels"]] = np.arange(len(z["instance_labels"]))
    kk = k[labels[ok]]
    s = np.einsum("nij,nj->ni", z["instance_unwhitening"][kk], local[ok]) + z["instance_mean"][kk]
    assert np.abs(s - scene[ok]).max() < 1e-3
    # Non-instance pixels have no local coordinates.
    assert not np.isfinite(local[~z["is_instance"][labels]]).any()
    # Scene coordinates lie on the pixels' bearings seen from the pose.
    cam = np.einsum("ij,hwj->hwi", z["rotation"][0], np.nan_to_num(scene[0])) + z["translation"][0]
    fin = np.isfinite(scene[0]).all(-1)
    unit = cam[fin] / np.linalg.norm(cam[fin], axis=-1, keepdims=True)
    # Exactly on the output pixel centre's bearing (not half a source pixel off it).
    assert np.abs(unit - z["bearings"][fin]).max() < 1e-5


def test_cache_targets_keep_the_source_pixels_distance_along_the_centre_bearing(tiny_city, tiny_cache):
    import gucr

    z = load_cache(tiny_cache, 64, 32, 4)
    ds = gucr.Dataset(str(tiny_city / "database"))
    i = 5
    rows, cols = centre_indices(ds.camera.height, 8), centre_indices(ds.camera.width, 16)
    depth = ds.load_depth(i)[np.ix_(rows, cols)]
    old = ds.load_scene_coordinates(i)[np.ix_(rows, cols)]
    scene = z["scene"][i]
    fin = np.isfinite(scene).all(-1)
    assert (fin == (depth > 0)).all() and fin.mean() > 0.2
    pose = ds.camera_from_world(i)
    centre = np.asarray(pose.centre)
    np.testing.assert_allclose(np.linalg.norm(scene[fin] - centre, axis=-1), depth[fin], rtol=1e-5)
    # The source pixel's own point is within its footprint of the target: half a source pixel of angle.
    half_pixel = math.pi / ds.camera.height
    assert (np.linalg.norm(old[fin] - scene[fin], axis=-1) <= depth[fin] * half_pixel * 1.01 + 1e-3).all()


def test_a_cache_of_an_older_layout_is_refused(tiny_cache, tmp_path):
    with np.load(tiny_cache) as z:
        old = {k: z[k] for k in z.files if k != "version"}
    path = tmp_path / "old.npz"
    np.savez(path, **old)
    with pytest.raises(DataError, match="layout version 1.*delete it"):
        load_cache(path, 64, 32, 4)


def test_a_cache_for_another_geometry_is_refused(tiny_cache):
    with pytest.raises(DataError, match="stride"):
        load_cache(tiny_cache, 64, 32, 8)


def test_a_folder_that_is_not_a_dataset_is_refused(tmp_path):
    from gucr_train.data import open_dataset

    with pytest.raises(DataError, match="dataset.json"):
        open_dataset(tmp_path)
