"""Augmentation that respects the geometry, and the learning-rate schedule.

A horizontal roll of an equirectangular panorama by ``k`` output columns is a
rotation of the camera about its own y axis (down) by ``2 pi k / w``: pixels
move, the world does not. So labels and per-pixel world targets (scene
coordinates, local whitened coordinates) roll with the image and keep their
values, and only the camera pose changes: ``R' = R_y R``, ``t' = R_y t``
(the camera centre stays put).
"""

from __future__ import annotations

import math

import torch


def yaw_matrix(angle: torch.Tensor) -> torch.Tensor:
    """``[N, 3, 3]`` rotations about the camera y axis that add ``angle`` to the longitude."""
    c, s = torch.cos(angle), torch.sin(angle)
    z, o = torch.zeros_like(angle), torch.ones_like(angle)
    return torch.stack([c, z, s, z, o, z, -s, z, c], dim=-1).reshape(angle.shape + (3, 3))


def roll_batch(batch: dict[str, torch.Tensor], shifts: list[int], stride: int) -> dict[str, torch.Tensor]:
    """Rolls image ``k * stride`` input columns and per-pixel targets ``k`` output columns, per sample.

    ``batch`` holds ``image [N, 3, H, W]``, per-pixel ``labels [N, h, w]``,
    ``scene``/``local [N, h, w, 3]``, and ``rotation [N, 3, 3]``,
    ``translation [N, 3]``; returns a new dict with the pose rotated to match.
    """
    out = dict(batch)
    w = batch["labels"].shape[-1]
    for key in ("image", "labels", "scene", "local"):
        if key not in batch:
            continue
        t = batch[key]
        dim = -1 if key in ("image", "labels") else -2
        factor = stride if key == "image" else 1
        out[key] = torch.stack([torch.roll(t[i], shifts=k * factor, dims=dim) for i, k in enumerate(shifts)])
    angle = torch.tensor([2.0 * math.pi * k / w for k in shifts], dtype=batch["rotation"].dtype)
    ry = yaw_matrix(angle)
    out["rotation"] = ry @ batch["rotation"]
    out["translation"] = torch.einsum("nij,nj->ni", ry, batch["translation"])
    return out


def colour_jitter(image: torch.Tensor, strength: float, generator: torch.Generator) -> torch.Tensor:
    """Random brightness, contrast and saturation factors in ``[1 - s, 1 + s]`` per image.

    ``image`` is ``[N, 3, H, W]`` in ``0..1``; the result is clamped to ``0..1``.
    """
    if strength <= 0:
        return image
    n = image.shape[0]

    def factor() -> torch.Tensor:
        return (1.0 + (torch.rand(n, generator=generator) * 2 - 1) * strength).view(n, 1, 1, 1)

    x = image * factor()
    mean = x.mean(dim=(1, 2, 3), keepdim=True)
    x = (x - mean) * factor() + mean
    grey = (0.299 * x[:, 0:1] + 0.587 * x[:, 1:2] + 0.114 * x[:, 2:3])
    x = (x - grey) * factor() + grey
    return x.clamp(0.0, 1.0)


def lr_factor(step: int, max_steps: int) -> float:
    """The paper's decay ``((1 - step / max_steps) ^ 0.9) ^ 2`` (0 at and past the end)."""
    if max_steps <= 0:
        return 1.0
    frac = min(max(step / max_steps, 0.0), 1.0)
    return ((1.0 - frac) ** 0.9) ** 2


def onecycle_factor(progress: float, warmup: float) -> float:
    """One cycle: linear from 0 to 1 over the first ``warmup`` of the training, then a cosine down to 0 at the end."""
    p = min(max(progress, 0.0), 1.0)
    if warmup > 0 and p < warmup:
        return max(p / warmup, 0.02)
    rest = (p - warmup) / max(1.0 - warmup, 1e-9)
    return 0.5 * (1.0 + math.cos(math.pi * rest))
