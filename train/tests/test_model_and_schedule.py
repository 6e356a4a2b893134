"""Model shapes at each stride, the learning-rate schedule, the configuration."""

import json
import subprocess
import sys
from pathlib import Path
from dataclasses import fields

import pytest
import torch

from gucr_train.augment import lr_factor
from gucr_train.config import TrainConfig, build_parser, parse_args
from gucr_train.model import CoordinateFCN, PoseNet, build_model


@pytest.mark.parametrize("stride", [1, 4, 8])
def test_tiny_fcn_gives_labels_plus_three_channels_at_the_output_stride(stride):
    cfg = TrainConfig(backbone="tiny", output_stride=stride, tiny_width=8, head_channels=16)
    model = build_model(11, cfg).eval()
    y = model(torch.zeros(2, 3, 32, 64))
    assert y.shape == (2, 14, 32 // stride, 64 // stride)


@pytest.mark.parametrize("backbone", ["resnet18", "resnet50"])
def test_resnet_fcn_is_dilated_to_one_eighth(backbone):
    cfg = TrainConfig(backbone=backbone, output_stride=8, head_channels=16)
    model = CoordinateFCN(5, cfg).eval()
    with torch.no_grad():
        y = model(torch.zeros(1, 3, 32, 64))
    assert y.shape == (1, 8, 4, 8)
    assert model.encoder.layer4[0].conv1.stride in ((1, 1),)


def test_dropout_is_2d_and_active_only_in_training():
    cfg = TrainConfig(backbone="tiny", tiny_width=8, head_channels=16, dropout=0.5)
    model = build_model(3, cfg)
    assert isinstance(model.dropout, torch.nn.Dropout2d) and model.dropout.p == 0.5
    x = torch.randn(1, 3, 32, 64)
    assert not torch.equal(model(x), model(x))
    model.eval()
    assert torch.equal(model(x), model(x))


def test_pretrained_loads_a_local_torchvision_file_and_refuses_a_missing_one(tmp_path):
    import torchvision

    ref = torchvision.models.resnet18(weights=None)
    path = tmp_path / "resnet18.pth"
    torch.save(ref.state_dict(), path)
    model = CoordinateFCN(3, TrainConfig(backbone="resnet18", pretrained=str(path), head_channels=16))
    assert torch.equal(model.encoder.stem[0].weight, ref.conv1.weight)
    with pytest.raises(FileNotFoundError, match="nothing is downloaded"):
        CoordinateFCN(3, TrainConfig(backbone="resnet18", pretrained=str(tmp_path / "none.pth")))


def test_posenet_outputs_a_position_and_a_unit_quaternion():
    model = build_model(3, TrainConfig(loss="posenet", backbone="tiny", tiny_width=8)).eval()
    assert isinstance(model, PoseNet)
    pos, q = model(torch.randn(2, 3, 32, 64))
    assert pos.shape == (2, 3) and q.shape == (2, 4)
    assert torch.allclose(q.norm(dim=1), torch.ones(2), atol=1e-5)


def test_schedule_is_the_papers_decay():
    assert lr_factor(0, 100) == 1.0
    assert lr_factor(50, 100) == pytest.approx((0.5**0.9) ** 2)
    assert lr_factor(100, 100) == 0.0
    assert lr_factor(150, 100) == 0.0
    values = [lr_factor(s, 100) for s in range(101)]
    assert all(a > b for a, b in zip(values, values[1:]))


def test_every_option_is_on_the_command_line_with_its_default():
    text = " ".join(build_parser().format_help().split())
    for f in fields(TrainConfig):
        assert "--" + f.name.replace("_", "-") in text, f.name
    assert "(default: l5-lrec-lab)" in text and "(default: 0.002)" in text and "(default: fast)" in text
    out = subprocess.run([sys.executable, "-m", "gucr_train", "--help"], capture_output=True, text=True, check=True, cwd=Path(__file__).resolve().parents[1]).stdout
    assert "--output-stride" in out and "--resume" in out


def test_command_line_round_trips_through_json():
    cfg = parse_args(["--backbone", "resnet18", "--output-stride", "8", "--no-roll", "--lr", "1e-3"])
    assert (cfg.backbone, cfg.output_stride, cfg.roll, cfg.lr) == ("resnet18", 8, False, 1e-3)
    assert TrainConfig.from_dict(json.loads(cfg.to_json())) == cfg
    with pytest.raises(ValueError, match="unknown configuration keys"):
        TrainConfig.from_dict({**cfg.to_dict(), "bogus": 1})


def test_unusable_values_are_refused_naming_the_option():
    with pytest.raises(SystemExit):
        parse_args(["--input-width", "100"])
    with pytest.raises(ValueError, match="--batch-size"):
        TrainConfig(batch_size=0).validate()
