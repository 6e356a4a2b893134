"""The one-time encoder step (gucr_train.pretrain): merging cities' caches, and a frozen encoder per city."""

import numpy as np
import pytest
import torch

from gucr_train.config import TrainConfig
from gucr_train.model import build_model
from gucr_train.pretrain import PretrainError, merge_caches


def _cache(num_instances: int, frames: int, seed: int, classes=("sky", "road")) -> tuple[dict, list[str]]:
    rng = np.random.default_rng(seed)
    nl = len(classes) + num_instances
    names = list(classes) + [f"building-{i}" for i in range(num_instances)]
    labels = rng.integers(-1, nl, (frames, 2, 4)).astype(np.int16)
    inst = np.arange(len(classes), nl)
    cache = {
        "rgb": rng.integers(0, 255, (frames, 8, 16, 3), dtype=np.uint8), "labels": labels,
        "scene": rng.normal(size=(frames, 2, 4, 3)).astype(np.float32), "local": rng.normal(size=(frames, 2, 4, 3)).astype(np.float32),
        "rotation": np.tile(np.eye(3), (frames, 1, 1)), "translation": np.zeros((frames, 3)),
        "bearings": np.ones((2, 4, 3), np.float32), "version": np.int64(3), "names": np.array([f"f{i}" for i in range(frames)]),
        "num_labels": np.int64(nl), "is_instance": np.isin(np.arange(nl), inst), "instance_labels": inst,
        "instance_mean": rng.normal(size=(num_instances, 3)), "instance_unwhitening": np.tile(np.eye(3) * (seed + 1), (num_instances, 1, 1)),
        "instance_whitening": np.tile(np.eye(3) / (seed + 1), (num_instances, 1, 1)), "geometry": np.array([16, 8, 4]),
        "source": np.array([f"city{seed}", "map"]),
    }
    return cache, names


def test_merge_shares_classes_by_name_and_gives_every_city_its_own_instances():
    a, na = _cache(3, 5, 0)
    b, nb = _cache(2, 4, 1, classes=("road", "sky", "tree"))
    m = merge_caches([a, b], [na, nb])
    names = list(m["label_names"])
    assert names[:2] == ["sky", "road"] and names.count("sky") == 1 and "tree" in names
    assert int(m["num_labels"]) == 2 + 3 + 2 + 1
    assert len(m["rgb"]) == 9 and m["labels"].shape == (9, 2, 4)
    # City b's "road" (its label 0) is city a's "road" (label 1); its first building is a label of its own.
    lb = b["labels"]
    merged_b = m["labels"][5:]
    assert np.all(merged_b[lb == 0] == names.index("road"))
    assert np.all(merged_b[lb == 3] == names.index("1:building-0"))
    assert np.all(merged_b[lb < 0] == -1)
    # Each instance keeps its own statistics, in the order of instance_labels.
    k = list(m["instance_labels"]).index(names.index("1:building-0"))
    assert np.allclose(m["instance_unwhitening"][k], np.eye(3) * 2)
    assert m["is_instance"].sum() == 5 and not m["is_instance"][names.index("tree")]


def test_merge_refuses_another_geometry():
    a, na = _cache(2, 3, 0)
    b, nb = _cache(2, 3, 1)
    b["geometry"] = np.array([32, 16, 4])
    with pytest.raises(PretrainError, match="geometry"):
        merge_caches([a, b], [na, nb])


def test_a_frozen_encoder_gets_no_gradient_and_keeps_its_batch_norm_statistics():
    torch.manual_seed(0)
    cfg = TrainConfig(tiny_width=8, head_channels=16, readout_channels=4, freeze_encoder=True)
    model = build_model(5, cfg)
    model.train()
    assert not model.encoder.training and model.classifier.training
    before = {k: v.clone() for k, v in model.encoder.state_dict().items()}
    out = model(torch.rand(2, 3, 32, 64), torch.randint(0, 5, (2, 8, 16)))
    out.square().mean().backward()
    assert all(p.grad is None for p in model.encoder.parameters())
    assert model.fuse[0].weight.grad is not None
    assert all(torch.equal(v, model.encoder.state_dict()[k]) for k, v in before.items())
