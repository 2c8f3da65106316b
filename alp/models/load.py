"""Loading a ``repr.pt`` into plain torchvision: :func:`load_backbone` for code outside alp.

A ``repr.pt`` (``alp pretrain``, an SSL baseline) is ``{"state_dict": torchvision ResNet
keys, "arch", "width", "norm", "input_pool", "widths", "mean", "std", ...}``. At width 1.0
the state dict loads into ``torchvision.models.resnet18()`` and friends; the smoke and cpu
scales' thin ResNets (width 0.125: 8..64 channels) fit no torchvision builder, so
:func:`load_backbone` builds torchvision's ``ResNet`` class itself with the recorded
stage widths (:class:`~alp.models.backbone.ScaledResNet`), and returns the input
transform alp's :class:`~alp.models.backbone.Backbone` applies before its body::

    model, transform = load_backbone("runs/rnd_alp/repr.pt")
    features = model.eval()(transform(images))  # images [B, 3, H, W] uint8 or float in [0, 1]

Files written before ``widths``/``mean``/``std`` were recorded load the same way: the
widths are read off the weights' shapes, and the normalisation was always ImageNet's.
"""
from __future__ import annotations

import os
from pathlib import Path

import torch
import torch.nn as nn
from torchvision.models.resnet import ResNet
from torchvision.transforms import v2

from alp.errors import UserError
from alp.models.backbone import ARCHS, AvgPool2x2, Backbone, ScaledResNet, group_norm


def torch_load(path: str | os.PathLike, what: str = "file"):
    """``torch.load`` on the CPU, tensors only; a missing or unreadable file is a UserError."""
    path = Path(path)
    if not path.is_file():
        raise UserError(f"{what} {path} does not exist")
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001 - any unreadable file is the user's
        raise UserError(f"{what} {path} is not a readable torch file: {str(e).splitlines()[0][:200]}") from None


def unwrap_state_dict(obj) -> tuple[dict[str, torch.Tensor], dict]:
    """A loaded ``repr.pt`` / checkpoint -> (plain state dict, metadata such as arch/width).

    Accepts a plain ``{key: tensor}`` dict or one wrapped as ``{"state_dict": ..., "arch": ...}``
    (or ``"model"``). Strips a DDP ``module.`` prefix and a classifier (``fc.*``, ViT ``heads.*``): not part of the body.
    """
    meta: dict = {}
    if isinstance(obj, dict):
        for key in ("state_dict", "model"):
            if isinstance(obj.get(key), dict):
                meta = {k: v for k, v in obj.items() if k != key and not isinstance(v, (dict, torch.Tensor))}
                obj = obj[key]
                break
    if not isinstance(obj, dict) or not obj or not all(isinstance(v, torch.Tensor) for v in obj.values()):
        raise UserError("init file is not a state dict of tensors (nor {'state_dict': ...})")
    sd = {k[len("module."):] if k.startswith("module.") else k: v for k, v in obj.items()}
    sd = {k: v for k, v in sd.items() if not k.startswith(("fc.", "heads."))}
    return sd, meta


def load_body_state_dict(module: nn.Module, state_dict: dict[str, torch.Tensor], what: str = "backbone") -> None:
    """Load ``state_dict`` into ``module`` strictly; a key or shape mismatch is a UserError naming keys.

    Parameter-free children (``avgpool``, an Identity ``fc``) have no keys, so a body's
    state dict loads into a whole :class:`ScaledResNet` too."""
    own = module.state_dict()
    missing = [k for k in own if k not in state_dict]
    unexpected = [k for k in state_dict if k not in own]
    shapes = [f"{k} {tuple(state_dict[k].shape)} vs {tuple(own[k].shape)}"
              for k in own if k in state_dict and state_dict[k].shape != own[k].shape]

    def few(keys):
        return ", ".join(keys[:4]) + (f" (+{len(keys) - 4} more)" if len(keys) > 4 else "")

    problems = []
    if missing:
        problems.append(f"{len(missing)} missing keys: {few(missing)}")
    if unexpected:
        problems.append(f"{len(unexpected)} unexpected keys: {few(unexpected)}")
    if shapes:
        problems.append(f"{len(shapes)} shape mismatches (file vs model): {few(shapes)}")
    if problems:
        raise UserError(f"{what} weights do not fit the model (check arch/width/norm): " + "; ".join(problems))
    module.load_state_dict(state_dict, strict=True)


def input_transform(input_pool: bool = True, mean=Backbone.MEAN, std=Backbone.STD) -> v2.Compose:
    """What alp's backbone does to an image before its ResNet body, as torchvision transforms.

    ``[B, 3, H, W]`` (or ``[3, H, W]``) RGB, uint8 in 0..255 or float in [0, 1] -> float32,
    normalised by ``mean``/``std``, then averaged over 2x2 blocks when ``input_pool``
    (``[.., H/2, W/2]``: the paper's input pool, which every alp ResNet run used so far)."""
    steps = [v2.ToDtype(torch.float32, scale=True), v2.Normalize(list(mean), list(std))]
    if input_pool:
        steps.append(AvgPool2x2())
    return v2.Compose(steps)


def _layer_counts(sd: dict[str, torch.Tensor]) -> list[int]:
    return [len({k.split(".")[1] for k in sd if k.startswith(f"layer{i}.")}) for i in range(1, 5)]


def _arch_of(sd: dict[str, torch.Tensor], path) -> str:
    """resnet18/34/50 from a state dict's blocks (a bottleneck block has a ``conv3``)."""
    bottleneck = any(k.startswith("layer1.0.conv3.") for k in sd)
    for name, (block, layers) in ARCHS.items():
        if (block.expansion == 4) == bottleneck and _layer_counts(sd) == layers:
            return name
    raise UserError(f"{path} holds no ResNet alp knows (blocks per stage {_layer_counts(sd)}); "
                    f"valid: {', '.join(ARCHS)}")


def load_backbone(path: str | os.PathLike) -> tuple[ResNet, v2.Compose]:
    """A ``repr.pt`` -> (torchvision ``ResNet`` holding its weights, the input transform).

    The model (a :class:`~alp.models.backbone.ScaledResNet`, a subclass of
    ``torchvision.models.ResNet``) has the recorded arch, stage widths and norm; its ``fc`` is
    an Identity, so ``model(transform(x))`` gives the features ``[B, C]`` that alp's
    ``Backbone(x)`` gives (the mean of layer4's map), and ``model.fc = nn.Linear(
    model.num_features, K)`` makes a classifier. Its stage maps come from torchvision's own
    tools, e.g. ``torchvision.models.feature_extraction.create_feature_extractor(model,
    ["layer1", ..., "layer4"])``. Returned in training mode, as torchvision's builders do.
    ``model.alp_meta`` holds the file's metadata (method, scale, frames...).

    Also loads a plain torchvision ResNet state dict (then: no input pool, ImageNet's
    normalisation). A file of a non-ResNet encoder (``sf_conv``, ``vit_b_16``) is a UserError.
    """
    sd, meta = unwrap_state_dict(torch_load(path, "representation"))
    arch = meta.get("arch") or _arch_of(sd, path)
    if arch not in ARCHS:
        raise UserError(f"{path} holds a {arch!r} encoder; load_backbone builds torchvision ResNets: "
                        f"{', '.join(ARCHS)} (other encoders: alp.models.build_backbone)")
    block, layers = ARCHS[arch]
    if "layer1.0.conv1.weight" not in sd:
        raise UserError(f"{path} is not a ResNet state dict (no layer1.0.conv1.weight); valid archs: {', '.join(ARCHS)}")
    # The widths the file records, else read off the weights (files from before they were recorded).
    widths = [int(w) for w in meta.get("widths") or [sd[f"layer{i}.0.conv1.weight"].shape[0] for i in range(1, 5)]]
    norm = meta.get("norm") or ("bn" if "bn1.running_mean" in sd else "gn")
    if norm not in ("bn", "gn"):
        raise UserError(f"{path} records norm={norm!r}; valid: bn, gn")
    model = ScaledResNet(block, layers, widths, norm_layer=group_norm if norm == "gn" else None)
    load_body_state_dict(model, sd, what=f"representation {path}")
    model.alp_meta = {"arch": arch, "widths": widths, "norm": norm, **meta}
    # A plain state dict says nothing of an input pool: torchvision's models have none.
    transform = input_transform(bool(meta.get("input_pool", False)), meta.get("mean") or Backbone.MEAN,
                                meta.get("std") or Backbone.STD)
    return model, transform
