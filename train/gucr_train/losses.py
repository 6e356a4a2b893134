"""The paper's five losses (Experiments), the PoseNet geometric loss and the accuracy metric.

Shapes: ``pred [N, L+3, h, w]`` (logits, then 3 coordinate channels),
``labels [N, h, w]`` int64, ``scene``/``local [N, h, w, 3]`` with NaN where
there is no truth, ``rotation [N, 3, 3]``, ``translation [N, 3]``
(camera_from_world: ``x_cam = R x + t``), ``bearings [h, w, 3]`` unit vectors.

For L1-L4 the 3 channels are world scene coordinates in the model's
normalised units: ``S = coord_mean + coord_scale * channels``, the
normalisation computed from the training data (a fixed affine map; it only
keeps the regression targets near unit size). For L5 they are the local
whitened coordinates ``C`` (already unit size by construction).

Every loss is a mean over the pixels it covers, so values do not depend on
the image size.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

IGNORE = -100


def _coords(pred: torch.Tensor, num_labels: int) -> torch.Tensor:
    """The 3 coordinate channels as ``[N, h, w, 3]``."""
    return pred[:, num_labels : num_labels + 3].permute(0, 2, 3, 1)


def scene_from_pred(pred: torch.Tensor, num_labels: int, coord_mean: torch.Tensor, coord_scale: torch.Tensor) -> torch.Tensor:
    """World scene coordinates ``[N, h, w, 3]`` predicted by an L1-L4 network."""
    return coord_mean + coord_scale * _coords(pred, num_labels)


def angle_between(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Angle (radians) between vectors along the last axis; stable near 0 and pi."""
    cross = torch.linalg.cross(a, b, dim=-1).norm(dim=-1)
    dot = (a * b).sum(dim=-1)
    return torch.atan2(cross, dot)


def l1_repr(scene_pred: torch.Tensor, rotation: torch.Tensor, translation: torch.Tensor, bearings: torch.Tensor) -> torch.Tensor:
    """L1-Repr: mean angle between the predicted point seen from the true pose and the pixel's bearing.

    The paper writes the chord ``|| (R S + t)/||R S + t|| - V ||`` (= 2 sin(angle/2)),
    the same to first order; the angle is what "spherical reprojection" measures.
    All pixels count.
    """
    cam = torch.einsum("nij,nhwj->nhwi", rotation, scene_pred) + translation[:, None, None, :]
    return angle_between(cam, bearings.expand_as(cam)).mean()


def l2_rec(scene_pred: torch.Tensor, scene_gt: torch.Tensor) -> torch.Tensor:
    """L2-Rec: mean Euclidean distance over pixels with a true scene coordinate."""
    ok = torch.isfinite(scene_gt).all(dim=-1)
    if not ok.any():
        return scene_pred.sum() * 0.0
    return (scene_pred[ok] - scene_gt[ok]).norm(dim=-1).mean()


def l3_rec_repr(scene_pred, scene_gt, rotation, translation, bearings, alpha: float = 0.02) -> torch.Tensor:
    """L3-Rec-Repr: ``alpha L1 + (1 - alpha) L2``."""
    return alpha * l1_repr(scene_pred, rotation, translation, bearings) + (1 - alpha) * l2_rec(scene_pred, scene_gt)


def cross_entropy(pred: torch.Tensor, labels: torch.Tensor, num_labels: int, class_weights: torch.Tensor | None = None) -> torch.Tensor:
    """Per-pixel cross entropy of the panoptic labels (pixels labelled ``IGNORE`` are skipped).

    ``class_weights`` (``[L]``, optional) weights each pixel by its true label's
    weight, normalised by the weights' sum (PyTorch's weighted mean).
    """
    return F.cross_entropy(pred[:, :num_labels], labels, weight=class_weights, ignore_index=IGNORE)


def balanced_class_weights(counts: torch.Tensor, power: float) -> torch.Tensor | None:
    """``freq^-power`` per label (0 counts treated as 1), scaled so the pixel-weighted mean is 1; ``None`` for power 0."""
    if power == 0:
        return None
    freq = counts.double().clamp(min=1) / counts.sum().clamp(min=1)
    w = freq.pow(-power)
    return (w / (freq * w).sum()).float()


def l4_rec_lab(pred, labels, scene_pred, scene_gt, num_labels: int, weight: float = 0.1, class_weights=None) -> torch.Tensor:
    """L4-Rec-Lab: cross entropy + ``weight`` x L2 on scene coordinates."""
    return cross_entropy(pred, labels, num_labels, class_weights) + weight * l2_rec(scene_pred, scene_gt)


def local_l2(pred: torch.Tensor, local_gt: torch.Tensor, num_labels: int) -> torch.Tensor:
    """Mean Euclidean distance of the local whitened coordinates over instance pixels."""
    return l2_rec(_coords(pred, num_labels), local_gt)


def local_metres(pred: torch.Tensor, labels: torch.Tensor, local_gt: torch.Tensor, num_labels: int,
                 label_to_instance: torch.Tensor, unwhitening: torch.Tensor) -> torch.Tensor:
    """Mean Euclidean error in metres, ``|W_l (C_pred - C_gt)|``, over instance pixels with a target.

    The whitened units stretch each building by its own extent (a 40 m facade's
    long axis is ~12 m per unit, its depth ~2 m): the error in metres weighs the
    axes as the metrics (and RANSAC) do. ``l`` is the pixel's true label.
    """
    ok = torch.isfinite(local_gt).all(dim=-1) & (labels >= 0)
    if not ok.any():
        return pred.sum() * 0.0
    k = label_to_instance[labels[ok]]
    ok_k = k >= 0
    if not ok_k.any():
        return pred.sum() * 0.0
    diff = (_coords(pred, num_labels)[ok] - local_gt[ok])[ok_k]
    metres = torch.einsum("nij,nj->ni", unwhitening[k[ok_k]], diff)
    return metres.norm(dim=-1).mean()


def l5_lrec_lab(pred, labels, local_gt, num_labels: int, weight: float = 0.5, class_weights=None,
                metres: tuple[torch.Tensor, torch.Tensor] | None = None) -> torch.Tensor:
    """L5-LRec-Lab (the method): cross entropy + ``weight`` x the local-coordinate error.

    The error is the paper's L2 in local whitened units, or with ``metres =
    (label_to_instance, unwhitening)`` the same error unwhitened, in metres
    (:func:`local_metres`).
    """
    ce = cross_entropy(pred, labels, num_labels, class_weights)
    if metres is None:
        return ce + weight * local_l2(pred, local_gt, num_labels)
    return ce + weight * local_metres(pred, labels, local_gt, num_labels, *metres)


def quaternion_to_matrix(q: torch.Tensor) -> torch.Tensor:
    """``[N, 4]`` (w, x, y, z) -> ``[N, 3, 3]``; the quaternion is normalised first."""
    q = F.normalize(q, dim=-1)
    w, x, y, z = q.unbind(-1)
    return torch.stack(
        [
            1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
        ],
        dim=-1,
    ).reshape(q.shape[:-1] + (3, 3))


def posenet_geometric(centre_pred, quat_pred, scene_gt, bearings) -> torch.Tensor:
    """PoseNet's geometric reprojection loss on the sphere.

    The true scene points of the image, seen from the predicted pose
    (``x_cam = R(q) (X - c)``), must lie along their pixels' bearings: the mean
    angle between them over pixels with a true scene coordinate.
    """
    r = quaternion_to_matrix(quat_pred)
    ok = torch.isfinite(scene_gt).all(dim=-1)
    x = torch.where(ok[..., None], scene_gt, torch.zeros_like(scene_gt))
    cam = torch.einsum("nij,nhwj->nhwi", r, x - centre_pred[:, None, None, :])
    ang = angle_between(cam, bearings.expand_as(cam))
    return ang[ok].mean() if ok.any() else centre_pred.sum() * 0.0


def posenet_direct(centre_pred, quat_pred, centre_gt, rotation_gt, centre_scale) -> torch.Tensor:
    """PoseNet's direct loss: position error in units of the data's spread plus the rotation matrices' distance.

    ``||(c - c*) / scale|| + ||R(q) - R*||_F`` per image, averaged. The
    matrix distance has no quaternion sign ambiguity; both terms are about 1
    for a wrong guess, so no weighting is needed.
    """
    pos = ((centre_pred - centre_gt) / centre_scale).norm(dim=-1)
    rot = (quaternion_to_matrix(quat_pred) - rotation_gt).flatten(1).norm(dim=-1)
    return (pos + rot).mean()


def unwhiten(labels: torch.Tensor, local: torch.Tensor, label_to_instance: torch.Tensor, mean: torch.Tensor, unwhitening: torch.Tensor):
    """``S = W_l C + M_l`` per pixel for instance labels; returns ``(S, is_instance)``."""
    k = label_to_instance[labels]
    inst = k >= 0
    kk = k.clamp(min=0)
    s = torch.einsum("...ij,...j->...i", unwhitening[kk], local) + mean[kk]
    return s, inst


def within(pred_scene: torch.Tensor, truth: torch.Tensor, keep: torch.Tensor, radius: float = 0.5) -> tuple[int, int]:
    """``(hits, total)`` over pixels in ``keep``: hits are within ``radius`` m of a finite truth.

    Pixels kept without a truth count as misses, as in gucr's metric.
    """
    d = (pred_scene - truth).norm(dim=-1)
    hit = keep & torch.isfinite(d) & (d <= radius)
    return int(hit.sum()), int(keep.sum())
