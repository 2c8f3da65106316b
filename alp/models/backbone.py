"""The visual backbone ``M_repr`` shared by pretraining and the downstream models.

A torchvision ResNet body (stem + layer1..4, no pooling/fc) behind the paper's 2x2
average pool of the RGB input. Its ``state_dict`` keys are exactly torchvision's
ResNet keys (``conv1.weight``, ``layer1.0.bn1.weight``...), so the same file loads into
Mask R-CNN's ``backbone.body`` and, at width 1.0, into ``torchvision.models.resnet*``.
At any width, :func:`alp.models.load_backbone` builds the torchvision ``ResNet`` that fits
a ``repr.pt`` and gives its input transform.

``width`` scales the channel counts (64 at width 1.0, as torchvision) so the smoke
and cpu scales can use a thin ResNet with the same code; torchvision's
``width_per_group`` only widens bottleneck interiors, so we scale the stage widths
by building the ResNet with a patched ``inplanes`` schedule below.
"""
from __future__ import annotations

from typing import Callable

import torch
import torch.nn as nn
import torchvision
from torchvision.models.resnet import BasicBlock, Bottleneck, ResNet

ARCHS: dict[str, tuple[type, list[int]]] = {
    "resnet18": (BasicBlock, [2, 2, 2, 2]),
    "resnet34": (BasicBlock, [3, 4, 6, 3]),
    "resnet50": (Bottleneck, [3, 4, 6, 3]),
}


def stage_widths(width: float) -> list[int]:
    """The four stages' widths (``planes``: 64, 128, 256, 512 at width 1.0), at least 8 each."""
    return [max(8, int(round(c * width))) for c in (64, 128, 256, 512)]


def group_norm(channels: int) -> nn.GroupNorm:
    """``norm=gn``: GroupNorm with groups of 4 channels, at most 32 groups (a function, not a
    lambda, so that models holding it pickle)."""
    return nn.GroupNorm(min(32, channels // 4) or 1, channels)


class _ScaledResNet(ResNet):
    """torchvision's ResNet with the four stage widths multiplied by ``width`` (or given as
    ``widths``, the ``planes`` of layer1..4); no ``avgpool``/``fc``: a body."""

    def __init__(self, block, layers, width: float = 1.0, norm_layer: Callable | None = None,
                 widths: list[int] | None = None):
        nn.Module.__init__(self)
        self._norm_layer = norm_layer or nn.BatchNorm2d
        widths = list(widths) if widths is not None else stage_widths(width)
        self.widths = widths
        self.inplanes = widths[0]
        self.dilation = 1
        self.groups = 1
        self.base_width = 64
        self.conv1 = nn.Conv2d(3, self.inplanes, kernel_size=7, stride=2, padding=3, bias=False)
        self.bn1 = self._norm_layer(self.inplanes)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(kernel_size=3, stride=2, padding=1)
        self.layer1 = self._make_layer(block, widths[0], layers[0])
        self.layer2 = self._make_layer(block, widths[1], layers[1], stride=2)
        self.layer3 = self._make_layer(block, widths[2], layers[2], stride=2)
        self.layer4 = self._make_layer(block, widths[3], layers[3], stride=2)
        self.stage_channels = [w * block.expansion for w in widths]
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
            elif isinstance(m, (nn.BatchNorm2d, nn.GroupNorm)):
                nn.init.constant_(m.weight, 1)
                nn.init.constant_(m.bias, 0)

    def forward_stages(self, x: torch.Tensor) -> list[torch.Tensor]:
        """[B, 3, H, W] -> feature maps of layer1..layer4 (strides 4, 8, 16, 32)."""
        x = self.maxpool(self.relu(self.bn1(self.conv1(x))))
        c2 = self.layer1(x)
        c3 = self.layer2(c2)
        c4 = self.layer3(c3)
        c5 = self.layer4(c4)
        return [c2, c3, c4, c5]


def build_resnet_body(arch: str = "resnet18", width: float = 1.0, norm: str = "bn") -> _ScaledResNet:
    """A ResNet body with torchvision's parameter names (``fc`` removed)."""
    if arch not in ARCHS:
        raise ValueError(f"unknown backbone arch {arch!r}; valid: {', '.join(ARCHS)}, vit_b_16")
    block, layers = ARCHS[arch]
    norm_layer = None
    if norm == "gn":
        norm_layer = group_norm
    elif norm != "bn":
        raise ValueError(f"unknown norm {norm!r}; valid: bn, gn")
    net = _ScaledResNet(block, layers, width=width, norm_layer=norm_layer)
    return net


class ScaledResNet(_ScaledResNet):
    """A whole torchvision ``ResNet`` (``avgpool`` and ``fc`` too) at any stage widths.

    ``forward``: ``[B, 3, H, W]`` (already transformed: normalised, pooled) -> ``[B, C]``,
    the globally pooled layer4 features when ``num_classes`` is 0 (``fc`` is an Identity),
    else logits. The ``state_dict`` keys are torchvision's (``fc.*`` only with classes).
    """

    def __init__(self, block, layers, widths: list[int], norm_layer: Callable | None = None, num_classes: int = 0):
        super().__init__(block, layers, norm_layer=norm_layer, widths=widths)
        self.avgpool = nn.AdaptiveAvgPool2d((1, 1))
        self.num_features = self.stage_channels[-1]
        self.fc = nn.Linear(self.num_features, num_classes) if num_classes else nn.Identity()


class AvgPool2x2(nn.AvgPool2d):
    """``nn.AvgPool2d(2)``, the same numbers bit for bit, faster on a CPU for even-sized maps.

    Why not the library's kernel alone: on CPU it loops over the four taps of each output
    scalar by scalar, and the 2x2 pool of 120x160 views was a third of the thin backbone's
    forward pass (CRL's encoder). Three vectorised adds of the four strided quarters, in the
    kernel's order of summation (top-left, top-right, bottom-left, bottom-right), then the
    division by 4, round exactly as it does (``tests/test_models.py`` checks the equality)."""

    def __init__(self):
        super().__init__(2)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.dim() != 4 or x.shape[-1] % 2 or x.shape[-2] % 2 or not x.dtype.is_floating_point:
            return super().forward(x)
        out = x[:, :, 0::2, 0::2] + x[:, :, 0::2, 1::2]
        out += x[:, :, 1::2, 0::2]
        out += x[:, :, 1::2, 1::2]
        return out.div_(4)


class Backbone(nn.Module):
    """``M_repr``: 2x2 average pool -> ResNet body -> global average pool.

    Input: RGB ``[B, 3, H, W]`` float in [0, 1] (or uint8, converted here).
    Output of ``forward``: features ``[B, features_dim]``.
    ``forward_maps`` gives the four stage maps for dense heads (Mask R-CNN FPN, depth).
    """

    MEAN = (0.485, 0.456, 0.406)
    STD = (0.229, 0.224, 0.225)

    def __init__(self, arch: str = "resnet18", width: float = 1.0, norm: str = "bn", input_pool: bool = True):
        super().__init__()
        self.arch, self.width = arch, width
        self.body = build_resnet_body(arch, width, norm)
        self.input_pool = AvgPool2x2() if input_pool else nn.Identity()
        self.stage_channels = list(self.body.stage_channels)
        self.features_dim = self.stage_channels[-1]
        self.register_buffer("mean", torch.tensor(self.MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(self.STD).view(1, 3, 1, 1), persistent=False)

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        if x.dtype == torch.uint8:
            x = x.float() / 255.0
        return (x - self.mean) / self.std

    def forward_maps(self, x: torch.Tensor) -> list[torch.Tensor]:
        return self.body.forward_stages(self.input_pool(self.normalize(x)))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.forward_maps(x)[-1].mean(dim=(2, 3))  # [B, C, h, w] -> [B, C]

    def export_state_dict(self) -> dict[str, torch.Tensor]:
        """torchvision-compatible keys (``conv1.weight``, ``layer1.0...``), for ``repr.pt``."""
        return {k: v.detach().cpu().clone() for k, v in self.body.state_dict().items()}


def build_backbone(arch: str = "resnet18", width: float = 1.0, norm: str = "bn", input_pool: bool = True) -> nn.Module:
    """Constructor used by every stage; ``arch`` in resnet18/34/50, ``vit_b_16`` or ``sf_conv``."""
    if arch.startswith("vit"):
        return ViTBackbone(arch)
    if arch == "sf_conv":
        return ConvEncoder()
    return Backbone(arch, width, norm, input_pool)


class ViTBackbone(nn.Module):
    """torchvision ViT encoder as ``M_repr`` (the paper's depth model uses ViT-B/16).

    ``forward`` returns the class token ``[B, hidden_dim]``; ``forward_tokens`` the patch
    tokens ``[B, N, hidden_dim]`` for a transformer decoder. The input is resized to the
    ViT's image size because its position embeddings are fixed.
    """

    def __init__(self, arch: str = "vit_b_16", image_size: int = 224):
        super().__init__()
        if arch != "vit_b_16":
            raise ValueError(f"unknown ViT arch {arch!r}; valid: vit_b_16")
        self.arch = arch
        self.vit = torchvision.models.vit_b_16(weights=None, image_size=image_size)
        self.vit.heads = nn.Identity()
        self.image_size = image_size
        self.features_dim = self.vit.hidden_dim
        self.stage_channels = [self.vit.hidden_dim]
        self.register_buffer("mean", torch.tensor(Backbone.MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(Backbone.STD).view(1, 3, 1, 1), persistent=False)

    def forward_tokens(self, x: torch.Tensor) -> torch.Tensor:
        if x.dtype == torch.uint8:
            x = x.float() / 255.0
        x = (x - self.mean) / self.std
        x = nn.functional.interpolate(x, size=(self.image_size, self.image_size), mode="bilinear", align_corners=False)
        x = self.vit._process_input(x)  # [B, 3, S, S] -> [B, N, D]
        cls = self.vit.class_token.expand(x.shape[0], -1, -1)
        return self.vit.encoder(torch.cat([cls, x], dim=1))  # [B, 1+N, D]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.forward_tokens(x)[:, 0]

    def export_state_dict(self) -> dict[str, torch.Tensor]:
        return {k: v.detach().cpu().clone() for k, v in self.vit.state_dict().items()}


class ConvEncoder(nn.Module):
    """Sample Factory's ViZDoom encoder shape, for throughput comparisons (``ppo_sf``).

    Input resized to 128x72 (W x H) unless it already has that size (``env.obs_size``), then conv 8x8/4 (32), 4x4/2 (64), 3x3/2 (128), ELU,
    and a 512-unit linear layer: about 1.3M parameters. Not a dense backbone: it has no
    feature maps for Mask R-CNN.
    """

    def __init__(self, size: tuple[int, int] = (72, 128), features_dim: int = 512):
        super().__init__()
        self.size = size
        self.conv = nn.Sequential(nn.Conv2d(3, 32, 8, 4), nn.ELU(), nn.Conv2d(32, 64, 4, 2), nn.ELU(),
                                  nn.Conv2d(64, 128, 3, 2), nn.ELU())
        with torch.no_grad():
            n = self.conv(torch.zeros(1, 3, *size)).numel()
        self.fc = nn.Sequential(nn.Linear(n, features_dim), nn.ELU())
        self.features_dim = features_dim
        self.stage_channels = [128]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """[B, 3, H, W] uint8 or float in [0, 1] -> [B, 512]."""
        if x.dtype == torch.uint8:
            # Frames arrive as [B, H, W, 3] permuted to [B, 3, H, W], i.e. channels-last in
            # memory: converting in that layout, in place, is ~2.5x faster than a strided copy.
            x = x.contiguous(memory_format=torch.channels_last).float().mul_(1.0 / 255.0).sub_(0.5)
        else:
            x = x - 0.5
        if tuple(x.shape[-2:]) != self.size:  # bilinear interpolation commutes with the -0.5 shift
            x = nn.functional.interpolate(x, size=self.size, mode="bilinear", align_corners=False)
        return self.fc(self.conv(x).flatten(1))

    def export_state_dict(self) -> dict[str, torch.Tensor]:
        return {k: v.detach().cpu().clone() for k, v in self.state_dict().items()}
