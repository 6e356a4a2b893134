"""The five losses, PoseNet's and the accuracy metric on small tensors with known values."""

import math

import pytest
import torch

from gucr_train import losses as L

NL = 3  # labels in these tests


def _pred(logits, coords):
    """``[1, NL+3, 1, P]`` from per-pixel logits ``[P, NL]`` and coordinates ``[P, 3]``."""
    return torch.cat([torch.tensor(logits, dtype=torch.float32), torch.tensor(coords, dtype=torch.float32)], dim=1).T[None, :, None, :]


def test_l2_rec_is_the_mean_distance_over_pixels_with_truth():
    pred = torch.tensor([[[[0.0, 0, 0], [1, 1, 1], [5, 5, 5]]]])  # [1, 1, 3, 3]
    gt = torch.tensor([[[[3.0, 4, 0], [1, 1, 1], [math.nan] * 3]]])
    assert L.l2_rec(pred, gt).item() == pytest.approx((5.0 + 0.0) / 2)


def test_l2_rec_without_truth_is_zero_and_differentiable():
    pred = torch.ones(1, 1, 2, 3, requires_grad=True)
    loss = L.l2_rec(pred, torch.full((1, 1, 2, 3), math.nan))
    loss.backward()
    assert loss.item() == 0.0 and pred.grad is not None


def test_l1_repr_is_the_angle_between_the_seen_point_and_the_bearing():
    # Identity pose; pixel 0's point lies on its bearing (angle 0), pixel 1's is 90 degrees off.
    scene = torch.tensor([[[[0.0, 0, 10], [5.0, 0, 0]]]])
    bearings = torch.tensor([[[0.0, 0, 1], [0.0, 0, 1]]])
    loss = L.l1_repr(scene, torch.eye(3)[None], torch.zeros(1, 3), bearings)
    assert loss.item() == pytest.approx(math.pi / 4, abs=1e-6)


def test_l1_repr_uses_the_pose():
    # A point 10 m ahead of a camera moved 10 m along +x sits at +x in the world.
    scene = torch.tensor([[[[10.0, 0, 10]]]])
    t = torch.tensor([[-10.0, 0, 0]])  # x_cam = x_world - (10, 0, 0)
    loss = L.l1_repr(scene, torch.eye(3)[None], t, torch.tensor([[[0.0, 0, 1]]]))
    assert loss.item() == pytest.approx(0.0, abs=1e-6)


def test_l3_mixes_l1_and_l2_with_alpha():
    scene = torch.tensor([[[[5.0, 0, 0]]]])
    gt = torch.tensor([[[[2.0, 0, 0]]]])
    b = torch.tensor([[[0.0, 0, 1]]])
    got = L.l3_rec_repr(scene, gt, torch.eye(3)[None], torch.zeros(1, 3), b, alpha=0.02)
    assert got.item() == pytest.approx(0.02 * math.pi / 2 + 0.98 * 3.0, abs=1e-5)


def test_l5_is_cross_entropy_plus_half_the_local_distance():
    logits = [[0.0, 0.0, 0.0], [10.0, 0.0, 0.0]]
    coords = [[1.0, 0, 0], [0.0, 0, 0]]
    pred = _pred(logits, coords)
    labels = torch.tensor([[[1, 0]]])
    local = torch.tensor([[[[1.0, 0, 2], [math.nan] * 3]]])  # only pixel 0 is an instance
    ce = (math.log(3) + (math.log(1 + 2 * math.exp(-10)))) / 2
    assert L.l5_lrec_lab(pred, labels, local, NL, 0.5).item() == pytest.approx(ce + 0.5 * 2.0, abs=1e-5)


def test_l4_is_cross_entropy_plus_a_tenth_of_the_scene_distance():
    logits = [[0.0, 0.0, 0.0]]
    pred = _pred(logits, [[0.0, 0, 0]])
    scene_pred = torch.tensor([[[[0.0, 0, 0]]]])
    gt = torch.tensor([[[[0.0, 6, 8]]]])
    got = L.l4_rec_lab(pred, torch.tensor([[[2]]]), scene_pred, gt, NL, 0.1)
    assert got.item() == pytest.approx(math.log(3) + 0.1 * 10.0, abs=1e-5)


def test_posenet_geometric_loss_is_zero_at_the_true_pose_and_grows_off_it():
    # Points on the bearings of a camera at the origin with the identity rotation.
    b = torch.nn.functional.normalize(torch.tensor([[[0.0, 0, 1], [1.0, 0, 1], [0.0, 1, 1]]]), dim=-1)
    scene = (b * torch.tensor([[[5.0], [7.0], [9.0]]]))[None]
    q = torch.tensor([[1.0, 0, 0, 0]])
    assert L.posenet_geometric(torch.zeros(1, 3), q, scene, b).item() == pytest.approx(0.0, abs=1e-6)
    assert L.posenet_geometric(torch.tensor([[1.0, 0, 0]]), q, scene, b).item() > 0.05


def test_quaternion_to_matrix_matches_a_known_rotation():
    half = math.sqrt(0.5)
    r = L.quaternion_to_matrix(torch.tensor([[half, 0, 0, half]]))  # 90 degrees about z
    assert torch.allclose(r[0], torch.tensor([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]]), atol=1e-6)


def test_unwhiten_and_within_count_like_gucr():
    lab2inst = torch.tensor([-1, 0, -1])
    mean = torch.tensor([[10.0, 0, 0]])
    unw = torch.eye(3)[None] * 2
    labels = torch.tensor([1, 1, 0])
    local = torch.tensor([[1.0, 0, 0], [0.0, 0, 0], [0.0, 0, 0]])
    s, inst = L.unwhiten(labels, local, lab2inst, mean, unw)
    assert torch.allclose(s[:2], torch.tensor([[12.0, 0, 0], [10.0, 0, 0]]))
    assert inst.tolist() == [True, True, False]
    truth = torch.tensor([[12.3, 0, 0], [math.nan] * 3, [0.0, 0, 0]])
    # Pixel 0 within 0.5 m, pixel 1 kept without truth (a miss), pixel 2 not kept.
    assert L.within(s, truth, inst, 0.5) == (1, 2)


def test_posenet_direct_loss_is_zero_at_the_truth_and_blind_to_the_quaternion_sign():
    from gucr_train.losses import posenet_direct, quaternion_to_matrix

    q = torch.nn.functional.normalize(torch.tensor([[0.9, 0.1, -0.3, 0.2]]), dim=1)
    r = quaternion_to_matrix(q)
    c = torch.tensor([[10.0, -4.0, 2.0]])
    scale = torch.tensor([100.0, 100.0, 1.0])
    assert float(posenet_direct(c, q, c, r, scale)) < 1e-6
    assert float(posenet_direct(c, -q, c, r, scale)) < 1e-6
    # 50 m off in x at a 100 m spread: 0.5.
    assert float(posenet_direct(c + torch.tensor([[50.0, 0, 0]]), q, c, r, scale)) == pytest.approx(0.5, abs=1e-5)
