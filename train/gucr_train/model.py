"""The fully convolutional network: per output pixel ``L`` label logits then 3 coordinates.

Encoders: ``tiny`` (a small strided CNN), ``resnet18`` and ``resnet50``
(torchvision, late stages dilated instead of strided so the deepest features
stay at 1/8 of the input). The decoder is FCN-style: 1x1 projections of the
stride-8 and stride-4 features fused by addition after bilinear upsampling,
then bilinear upsampling to the output stride (1, 4 or 8). 2D dropout sits on
the last features, before the 1x1 classifier.

Two structural options make the network fit a panorama (the ``fast`` recipe,
``config.RECIPES``):

* ``padding="spherical"``: every 3x3 convolution pads its input as the sphere
  continues it -- circularly in azimuth (the panorama has no seam) and, past
  the poles, with the rows beyond the pole, which are the edge rows turned by
  180 degrees of azimuth. With it the network is equivariant to yaw by
  construction (exactly for rolls by a multiple of its largest stride), so no
  roll augmentation has to teach it, and it cannot lean on the absolute image
  column (the driving direction) as zero padding lets it.
* ``elevation_input``: the latitude of every pixel, ``1 - 2 (row + 0.5) / H``,
  is an extra input channel of the encoder (``tiny``) and of the decoder; it is
  a true cue for an upright camera (road below, sky above), unlike azimuth.
* ``readout="per-label"``: the 3 coordinates come from a linear readout of
  ``readout_channels`` shared features chosen by the pixel's label (one
  ``3 x readout_channels`` matrix and bias per label: each building gets its
  own regressor on shared features, as ACE's head is one per scene). Training
  selects the readout by the true label, the exported graph by the argmax
  label, which is also the label gucr unwhitens with.

The output layout is gucr's ``labels_then_xyz_nchw``: ``[N, L + 3, H/s, W/s]``.
"""

from __future__ import annotations

from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

from .config import TrainConfig


def spherical_pad(x: torch.Tensor, p: int) -> torch.Tensor:
    """Pads ``[N, C, H, W]`` by ``p`` on every side as the sphere continues an equirectangular image.

    Azimuth wraps (columns ``W - p..W`` before column 0, ``0..p`` after the
    last); beyond each pole come the ``p`` edge rows in reverse order, turned by
    half a turn of azimuth (``W / 2`` columns), which is where the great circle
    through the pole continues. Exports to ONNX as slices and concatenations.
    """
    if p <= 0:
        return x
    h, w = int(x.shape[-2]), int(x.shape[-1])
    half = w // 2
    if p <= h:
        top = x[..., :p, :].flip(-2)
        bottom = x[..., -p:, :].flip(-2)
        top = torch.cat([top[..., half:], top[..., :half]], dim=-1)
        bottom = torch.cat([bottom[..., half:], bottom[..., :half]], dim=-1)
        x = torch.cat([top, x, bottom], dim=-2)
    else:
        # Padding taller than the image (small test inputs, deep dilations): follow the great circle over
        # both poles as often as needed, turning half a turn at each.
        turned = torch.cat([x[..., half:], x[..., :half]], dim=-1)

        def row(r: int) -> torch.Tensor:
            shift = False
            while r < 0 or r >= h:
                r, shift = (-1 - r if r < 0 else 2 * h - 1 - r), not shift
            return (turned if shift else x)[..., r : r + 1, :]

        x = torch.cat([row(r) for r in range(-p, 0)] + [x] + [row(r) for r in range(h, h + p)], dim=-2)
    if p > w:
        reps = -(-p // w)
        x = torch.cat([x] * (2 * reps + 1), dim=-1)[..., reps * w - p : reps * w + w + p]
        return x
    return torch.cat([x[..., -p:], x, x[..., :p]], dim=-1)


class SphericalConv2d(nn.Conv2d):
    """A ``Conv2d`` whose ``padding`` is done by :func:`spherical_pad` instead of zeros."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.sphere_pad = int(self.padding[0]) if isinstance(self.padding, tuple) else int(self.padding)
        self.padding = (0, 0)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return super().forward(spherical_pad(x, self.sphere_pad))


def make_spherical(module: nn.Module) -> nn.Module:
    """Replaces every padded ``Conv2d`` in ``module`` by a :class:`SphericalConv2d` with the same weights."""
    for name, child in module.named_children():
        if isinstance(child, nn.Conv2d) and not isinstance(child, SphericalConv2d) and child.padding not in ((0, 0), 0):
            pad = child.padding[0] if isinstance(child.padding, tuple) else child.padding
            if child.padding[0] != child.padding[1]:
                raise ValueError(f"{name}: spherical padding needs equal padding in both directions, not {child.padding}")
            new = SphericalConv2d(
                child.in_channels, child.out_channels, child.kernel_size, stride=child.stride, padding=pad,
                dilation=child.dilation, groups=child.groups, bias=child.bias is not None,
            )
            new.load_state_dict(child.state_dict())
            setattr(module, name, new)
        else:
            make_spherical(child)
    return module


def elevation_plane(x: torch.Tensor) -> torch.Tensor:
    """``[N, 1, H, W]``: each row's latitude scaled to ``(-1, 1)`` (``1 - 2 (row + 0.5) / H``, up positive)."""
    n, _, h, w = x.shape
    rows = torch.arange(h, dtype=x.dtype, device=x.device)
    lat = 1.0 - 2.0 * (rows + 0.5) / h
    return lat.view(1, 1, h, 1).expand(n, 1, h, w)


def _conv_bn(cin: int, cout: int, stride: int = 1, dilation: int = 1) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(cin, cout, 3, stride=stride, padding=dilation, dilation=dilation, bias=False),
        nn.BatchNorm2d(cout),
        nn.ReLU(inplace=True),
    )


class TinyEncoder(nn.Module):
    """Strided convolutions to 1/8, then dilated ones for context."""

    def __init__(self, width: int = 32, in_channels: int = 3):
        super().__init__()
        w = width
        self.stem = nn.Sequential(_conv_bn(in_channels, w, 2), _conv_bn(w, w))  # 1/2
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
        self.elevation = bool(config.elevation_input)
        self.per_label = config.readout == "per-label"
        if config.backbone == "tiny":
            self.encoder: nn.Module = TinyEncoder(config.tiny_width, 4 if self.elevation else 3)
            self.encoder_elevation = self.elevation
        else:
            self.encoder = ResNetEncoder(18 if config.backbone == "resnet18" else 50, config.pretrained)
            self.encoder_elevation = False
        c = config.head_channels
        self.proj8 = nn.Sequential(nn.Conv2d(self.encoder.channels8, c, 1, bias=False), nn.BatchNorm2d(c), nn.ReLU(True))
        self.proj4 = nn.Sequential(nn.Conv2d(self.encoder.channels4, c, 1, bias=False), nn.BatchNorm2d(c), nn.ReLU(True))
        self.fuse = _conv_bn(c + (1 if self.elevation else 0), c)
        self.context = _conv_bn(c, c, dilation=2) if config.decoder_context else None
        self.dropout = nn.Dropout2d(config.dropout)
        if self.per_label:
            k = config.readout_channels
            self.classifier = nn.Conv2d(c, num_labels, 1)
            self.readout_features = nn.Sequential(nn.Conv2d(c, k, 1), nn.ReLU(True))
            self.shared_readout = nn.Conv2d(k, 3, 1)
            # One 3 x k matrix and bias per label, gathered per pixel by its label; zero at the start so that every
            # label begins from the shared readout.
            self.label_weight = nn.Parameter(torch.zeros(num_labels, 3, k))
            self.label_bias = nn.Parameter(torch.zeros(num_labels, 3))
        else:
            self.classifier = nn.Conv2d(c, num_labels + 3, 1)
        if config.padding == "spherical":
            make_spherical(self)
        self.frozen_encoder = bool(config.freeze_encoder)
        if self.frozen_encoder:
            self.encoder.requires_grad_(False)
            self.encoder.eval()

    def train(self, mode: bool = True):
        """As ``nn.Module.train``, but a frozen encoder stays in eval mode (its batch-norm statistics fixed)."""
        super().train(mode)
        if self.frozen_encoder:
            self.encoder.eval()
        return self

    def features(self, x: torch.Tensor) -> torch.Tensor:
        """The decoder's last features ``[N, c, H/s', W/s']`` (s' = 8 or 4) before the classifier."""
        inp = torch.cat([x, elevation_plane(x)], dim=1) if self.encoder_elevation else x
        if self.frozen_encoder and self.training:
            with torch.no_grad():
                f4, f8 = self.encoder(inp)
        else:
            f4, f8 = self.encoder(inp)
        y8 = self.proj8(f8)
        if self.output_stride == 8:
            y = y8
        else:
            y = self.proj4(f4) + F.interpolate(y8, size=f4.shape[-2:], mode="bilinear", align_corners=False)
        if self.elevation:
            y = torch.cat([y, elevation_plane(y)], dim=1)
        y = self.fuse(y)
        if self.context is not None:
            y = y + self.context(y)
        return self.dropout(y)

    def forward(self, x: torch.Tensor, labels: torch.Tensor | None = None) -> torch.Tensor:
        """``[N, L + 3, h, w]``; ``labels [N, h, w]`` (training) choose the per-label readout, else the argmax does."""
        h, w = x.shape[-2:]
        y = self.features(x)
        if self.output_stride == 1:
            y = F.interpolate(y, size=(h, w), mode="bilinear", align_corners=False)
        if not self.per_label:
            return self.classifier(y)
        logits = self.classifier(y)
        z = self.readout_features(y)
        chosen = logits.argmax(dim=1) if labels is None else labels.clamp(min=0)  # [N, h, w]
        weight = self.label_weight[chosen]  # [N, h, w, 3, k]
        own = torch.einsum("nkhw,nhwck->nchw", z, weight) + self.label_bias[chosen].permute(0, 3, 1, 2)
        return torch.cat([logits, self.shared_readout(z) + own], dim=1)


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
