"""The fully convolutional network: per output pixel ``L`` label logits then 3 coordinates.

Encoders: ``tiny`` (a small strided CNN), ``resnet18`` and ``resnet50``
(torchvision, late stages dilated instead of strided so the deepest features
stay at 1/8 of the input). The decoder is FCN-style: 1x1 projections of the
stride-8 and stride-4 features fused by addition after bilinear upsampling,
then bilinear upsampling to the output stride (1, 4 or 8). 2D dropout sits on
the last features, before the 1x1 classifier.

The output layout is gucr's ``labels_then_xyz_nchw``: ``[N, L + 3, H/s, W/s]``.
"""

from __future__ import annotations

from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

from .config import TrainConfig


def _conv_bn(cin: int, cout: int, stride: int = 1, dilation: int = 1) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(cin, cout, 3, stride=stride, padding=dilation, dilation=dilation, bias=False),
        nn.BatchNorm2d(cout),
        nn.ReLU(inplace=True),
    )


class TinyEncoder(nn.Module):
    """Strided convolutions to 1/8, then dilated ones for context."""

    def __init__(self, width: int = 32):
        super().__init__()
        w = width
        self.stem = nn.Sequential(_conv_bn(3, w, 2), _conv_bn(w, w))  # 1/2
        self.stage4 = nn.Sequential(_conv_bn(w, 2 * w, 2), _conv_bn(2 * w, 2 * w))  # 1/4
        self.stage8 = nn.Sequential(
            _conv_bn(2 * w, 4 * w, 2),
            _conv_bn(4 * w, 4 * w, dilation=2),
            _conv_bn(4 * w, 4 * w, dilation=4),
            _conv_bn(4 * w, 4 * w, dilation=8),
        )  # 1/8
        self.channels4, self.channels8 = 2 * w, 4 * w

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        f4 = self.stage4(self.stem(x))
        return f4, self.stage8(f4)


def _dilate_stage(stage: nn.Module, dilation: int) -> None:
    """Turns a torchvision ResNet stage's stride 2 into stride 1 with dilated 3x3 convolutions."""
    for m in stage.modules():
        if isinstance(m, nn.Conv2d):
            if m.stride == (2, 2):
                m.stride = (1, 1)
            if m.kernel_size == (3, 3):
                m.dilation = (dilation, dilation)
                m.padding = (dilation, dilation)


class ResNetEncoder(nn.Module):
    """torchvision ResNet with layer3/layer4 dilated (2, 4): features at 1/4 and 1/8."""

    def __init__(self, depth: int, pretrained: str = ""):
        super().__init__()
        import torchvision  # noqa: PLC0415

        net = {18: torchvision.models.resnet18, 50: torchvision.models.resnet50}[depth](weights=None)
        if pretrained:
            path = Path(pretrained)
            if not path.is_file():
                raise FileNotFoundError(
                    f"--pretrained {path} does not exist: pass a local torchvision resnet{depth} weights file "
                    "(e.g. resnet18-f37072fd.pth); nothing is downloaded"
                )
            state = torch.load(path, map_location="cpu", weights_only=True)
            missing, unexpected = net.load_state_dict(state, strict=False)
            if [k for k in missing if not k.startswith("fc.")]:
                raise ValueError(f"--pretrained {path} is not a resnet{depth} state dict (missing {missing[:4]}...)")
        _dilate_stage(net.layer3, 2)
        _dilate_stage(net.layer4, 4)
        self.stem = nn.Sequential(net.conv1, net.bn1, net.relu, net.maxpool)
        self.layer1, self.layer2, self.layer3, self.layer4 = net.layer1, net.layer2, net.layer3, net.layer4
        expansion = 1 if depth == 18 else 4
        self.channels4, self.channels8 = 64 * expansion, 512 * expansion

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        f4 = self.layer1(self.stem(x))
        return f4, self.layer4(self.layer3(self.layer2(f4)))


class CoordinateFCN(nn.Module):
    """Encoder + FCN decoder with ``num_labels + 3`` output channels at the output stride."""

    def __init__(self, num_labels: int, config: TrainConfig):
        super().__init__()
        self.num_labels = num_labels
        self.output_stride = config.output_stride
        if config.backbone == "tiny":
            self.encoder: nn.Module = TinyEncoder(config.tiny_width)
        else:
            self.encoder = ResNetEncoder(18 if config.backbone == "resnet18" else 50, config.pretrained)
        c = config.head_channels
        self.proj8 = nn.Sequential(nn.Conv2d(self.encoder.channels8, c, 1, bias=False), nn.BatchNorm2d(c), nn.ReLU(True))
        self.proj4 = nn.Sequential(nn.Conv2d(self.encoder.channels4, c, 1, bias=False), nn.BatchNorm2d(c), nn.ReLU(True))
        self.fuse = _conv_bn(c, c)
        self.dropout = nn.Dropout2d(config.dropout)
        self.classifier = nn.Conv2d(c, num_labels + 3, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h, w = x.shape[-2:]
        f4, f8 = self.encoder(x)
        y8 = self.proj8(f8)
        if self.output_stride == 8:
            y = y8
        else:
            y = self.proj4(f4) + F.interpolate(y8, size=f4.shape[-2:], mode="bilinear", align_corners=False)
        y = self.classifier(self.dropout(self.fuse(y)))
        if self.output_stride == 1:
            y = F.interpolate(y, size=(h, w), mode="bilinear", align_corners=False)
        return y


class PoseNet(nn.Module):
    """PoseNet baseline: ResNet encoder -> global pooling -> position (3) + quaternion (4)."""

    def __init__(self, config: TrainConfig):
        super().__init__()
        if config.backbone == "tiny":
            self.encoder: nn.Module = TinyEncoder(config.tiny_width)
        else:
            self.encoder = ResNetEncoder(18 if config.backbone == "resnet18" else 50, config.pretrained)
        self.fc = nn.Sequential(nn.Linear(self.encoder.channels8, 512), nn.ReLU(True), nn.Dropout(config.dropout))
        self.position = nn.Linear(512, 3)
        self.rotation = nn.Linear(512, 4)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        _, f8 = self.encoder(x)
        z = self.fc(f8.mean(dim=(2, 3)))
        return self.position(z), F.normalize(self.rotation(z), dim=1)


def build_model(num_labels: int, config: TrainConfig) -> nn.Module:
    """The network of ``config.loss``: :class:`PoseNet` for ``posenet``, else :class:`CoordinateFCN`."""
    if config.loss == "posenet":
        return PoseNet(config)
    return CoordinateFCN(num_labels, config)
