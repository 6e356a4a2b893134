"""The fast recipe's parts: spherical padding, yaw equivariance, the per-label readout, the loss in metres,
recipes on the command line, hold-out of small datasets, the one-cycle schedule, --init-from."""

import math

import numpy as np
import pytest
import torch

from gucr_train import losses as L
from gucr_train.augment import onecycle_factor
from gucr_train.config import LEGACY_VALUES, TrainConfig, parse_args
from gucr_train.data import holdout_mask
from gucr_train.model import SphericalConv2d, build_model, elevation_plane, spherical_pad
from gucr_train.train import load_matching_weights


def test_spherical_pad_wraps_azimuth_and_continues_over_the_poles():
    h, w = 4, 8
    x = torch.arange(h * w, dtype=torch.float32).view(1, 1, h, w)
    y = spherical_pad(x, 1)
    assert y.shape == (1, 1, h + 2, w + 2)
    inner = y[0, 0, 1:-1]
    assert torch.equal(inner[:, 1:-1], x[0, 0])
    # Azimuth wraps: the column left of column 0 is the last column, and the other way round.
    assert torch.equal(inner[:, 0], x[0, 0, :, -1])
    assert torch.equal(inner[:, -1], x[0, 0, :, 0])
    # Past the north pole, column c continues as row 0 at column c + w/2 (and the same at the south pole).
    for c in range(w):
        assert y[0, 0, 0, 1 + c] == x[0, 0, 0, (c + w // 2) % w]
        assert y[0, 0, -1, 1 + c] == x[0, 0, -1, (c + w // 2) % w]


def test_spherical_padding_makes_the_network_yaw_equivariant():
    torch.manual_seed(0)
    cfg = TrainConfig(tiny_width=8, head_channels=16, readout_channels=8)
    model = build_model(6, cfg).eval()
    assert any(isinstance(m, SphericalConv2d) for m in model.modules())
    x = torch.rand(1, 3, 32, 64)
    with torch.no_grad():
        y = model(x)
        # A roll by a multiple of the encoder's largest stride (8 input columns = 2 output columns).
        y_rolled = model(torch.roll(x, 16, dims=-1))
    assert torch.allclose(torch.roll(y, 4, dims=-1), y_rolled, atol=1e-4)
    zeros = build_model(6, TrainConfig(tiny_width=8, head_channels=16, padding="zeros", readout="shared")).eval()
    with torch.no_grad():
        z, z_rolled = zeros(x), zeros(torch.roll(x, 16, dims=-1))
    assert not torch.allclose(torch.roll(z, 4, dims=-1), z_rolled, atol=1e-4)


def test_elevation_plane_is_the_latitude_scaled_to_unit():
    e = elevation_plane(torch.zeros(2, 3, 4, 6))
    assert e.shape == (2, 1, 4, 6)
    assert torch.allclose(e[0, 0, :, 0], torch.tensor([0.75, 0.25, -0.25, -0.75]))


def test_the_per_label_readout_uses_the_pixels_label_and_the_argmax_at_export():
    torch.manual_seed(1)
    cfg = TrainConfig(tiny_width=8, head_channels=16, readout_channels=4)
    model = build_model(5, cfg).eval()
    with torch.no_grad():
        model.label_weight.normal_()
        model.label_bias.normal_()
    x = torch.rand(2, 3, 32, 64)
    with torch.no_grad():
        free = model(x)
        argmax = free[:, :5].argmax(1)
        forced = model(x, argmax)
        other = model(x, (argmax + 1) % 5)
    assert torch.allclose(free, forced)
    assert torch.equal(free[:, :5], other[:, :5])
    assert not torch.allclose(free[:, 5:], other[:, 5:])
    # The readout of label l is shared(z) + W_l z + b_l.
    with torch.no_grad():
        z = model.readout_features(model.features(x))
        want = model.shared_readout(z) + torch.einsum("nkhw,nhwck->nchw", z, model.label_weight[argmax])
        want = want + model.label_bias[argmax].permute(0, 3, 1, 2)
    assert torch.allclose(free[:, 5:], want, atol=1e-5)


def test_the_coordinate_loss_in_metres_is_the_unwhitened_distance():
    nl = 3
    pred = torch.zeros(1, nl + 3, 1, 2)
    pred[0, nl:, 0, 0] = torch.tensor([1.0, 0.0, 0.0])
    pred[0, nl:, 0, 1] = torch.tensor([0.0, 1.0, 0.0])
    labels = torch.tensor([[[2, 2]]])
    local_gt = torch.zeros(1, 1, 2, 3)
    label_to_instance = torch.tensor([-1, -1, 0])
    unwhitening = torch.diag(torch.tensor([10.0, 2.0, 1.0])).unsqueeze(0)
    got = L.local_metres(pred, labels, local_gt, nl, label_to_instance, unwhitening)
    assert got.item() == pytest.approx((10.0 + 2.0) / 2)
    # Pixels without a target or of a class label do not count.
    local_gt[0, 0, 1] = float("nan")
    assert L.local_metres(pred, labels, local_gt, nl, label_to_instance, unwhitening).item() == pytest.approx(10.0)
    labels[0, 0, 0] = 0
    assert L.local_metres(pred, labels, local_gt, nl, label_to_instance, unwhitening).item() == 0.0


def test_a_recipe_sets_defaults_and_explicit_options_win():
    fast = parse_args([])
    assert (fast.recipe, fast.padding, fast.readout, fast.roll) == ("fast", "spherical", "per-label", False)
    prev = parse_args(["--recipe", "previous", "--lr", "0.005"])
    assert (prev.padding, prev.readout, prev.roll, prev.coord_loss, prev.lr) == ("zeros", "shared", True, "whitened", 0.005)
    paper = parse_args(["--recipe", "paper"])
    assert (paper.backbone, paper.input_width, paper.output_stride, paper.epochs) == ("resnet50", 512, 1, 3000)
    assert TrainConfig.for_recipe("previous", seed=3).seed == 3


def test_a_config_from_an_older_trainer_reads_as_it_was_trained():
    old = {k: v for k, v in TrainConfig.for_recipe("previous").to_dict().items() if k not in LEGACY_VALUES}
    cfg = TrainConfig.from_dict(old)
    assert (cfg.padding, cfg.readout, cfg.coord_loss, cfg.schedule, cfg.elevation_input) == ("zeros", "shared", "whitened", "paper", False)
    with pytest.raises(ValueError, match="unknown configuration keys"):
        TrainConfig.from_dict({**old, "nonsense": 1})


@pytest.mark.parametrize("n,every,held", [(1146, 25, 46), (40, 10, 4), (30, 25, 2), (10, 25, 2), (4, 25, 1), (2, 25, 0), (100, 0, 0)])
def test_small_datasets_still_hold_out_frames(n, every, held):
    mask = holdout_mask(n, every)
    assert mask.sum() == held
    if held:
        assert (~mask).sum() >= n - held


def test_onecycle_warms_up_then_decays_to_zero():
    assert onecycle_factor(0.0, 0.1) == pytest.approx(0.02)
    assert onecycle_factor(0.05, 0.1) == pytest.approx(0.5)
    assert onecycle_factor(0.1, 0.1) == pytest.approx(1.0)
    assert onecycle_factor(0.55, 0.1) == pytest.approx(0.5)
    assert onecycle_factor(1.0, 0.1) == pytest.approx(0.0, abs=1e-12)
    after = [onecycle_factor(p, 0.1) for p in np.linspace(0.1, 1.0, 50)]
    assert all(a >= b for a, b in zip(after, after[1:]))
    assert math.isclose(onecycle_factor(2.0, 0.1), 0.0, abs_tol=1e-12)


def test_init_from_copies_the_shared_layers_and_leaves_the_label_layers_fresh(tmp_path):
    torch.manual_seed(2)
    cfg = TrainConfig(tiny_width=8, head_channels=16, readout_channels=4)
    donor = build_model(7, cfg)
    path = tmp_path / "donor.pt"
    torch.save({"model": donor.state_dict()}, path)
    model = build_model(4, cfg)  # another city: another label count
    n = load_matching_weights(model, path)
    assert n > 10
    assert torch.equal(model.encoder.stem[0][0].weight, donor.encoder.stem[0][0].weight)
    assert model.classifier.weight.shape[0] == 4
    with pytest.raises(FileNotFoundError, match="does not exist"):
        load_matching_weights(model, tmp_path / "none.pt")
    with pytest.raises(ValueError, match="no tensor matches"):
        torch.save({"model": {"x": torch.zeros(1)}}, path)
        load_matching_weights(model, path)


def test_void_and_masked_pixels_carry_no_loss_and_are_not_scored(tmp_path):
    from gucr_train.data import IGNORED
    from gucr_train.train import Data

    n, h, w, nl = 4, 2, 4, 3
    labels = np.full((n, h, w), 2, np.int16)
    labels[:, 0, 0] = IGNORED
    scene = np.ones((n, h, w, 3), np.float32)
    scene[:, 0, 0] = np.nan
    cache = {
        "rgb": np.zeros((n, 8, 16, 3), np.uint8), "labels": labels, "scene": scene, "local": scene.copy(),
        "rotation": np.tile(np.eye(3), (n, 1, 1)), "translation": np.zeros((n, 3)), "bearings": np.zeros((h, w, 3), np.float32),
        "num_labels": np.int64(nl), "is_instance": np.array([False, False, True]), "instance_labels": np.array([2]),
        "instance_mean": np.zeros((1, 3)), "instance_unwhitening": np.eye(3)[None], "instance_whitening": np.eye(3)[None],
    }
    data = Data(cache, holdout_every=0)
    assert int(data.labels[0, 0, 0]) == L.IGNORE
    assert int(data.label_counts.sum()) == n * (h * w - 1)
    pred = torch.zeros(1, nl + 3, h, w, requires_grad=True)
    loss = L.cross_entropy(pred, data.labels[:1], nl)
    loss.backward()
    assert torch.all(pred.grad[0, :, 0, 0] == 0) and torch.any(pred.grad[0, :, 0, 1] != 0)
