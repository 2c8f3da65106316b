"""Where a downstream model's backbone starts: scratch, torchvision's ImageNet weights or an
``alp pretrain`` ``repr.pt`` (strictly checked), and the backbone shape an init file records."""
from __future__ import annotations

from pathlib import Path

import torch

from alp.errors import UserError
from alp.models.load import torch_load, unwrap_state_dict


def imagenet_state_dict(arch: str, width: float, init_file: str | None) -> dict[str, torch.Tensor]:
    """torchvision's ImageNet weights for ``arch`` (downloaded or cached), or ``init_file``."""
    if init_file:
        return unwrap_state_dict(torch_load(init_file, "init_file"))[0]
    if width != 1.0:
        raise UserError(f"ImageNet weights exist only for width 1.0, not width {width}")
    import torchvision

    try:
        weights = torchvision.models.get_model_weights(arch).IMAGENET1K_V1
    except (ValueError, AttributeError):
        raise UserError(f"torchvision has no ImageNet weights for {arch!r}") from None
    try:
        sd = torch.hub.load_state_dict_from_url(weights.url, progress=False, map_location="cpu")
    except Exception as e:  # noqa: BLE001 - no network, blocked host...
        raise UserError(f"could not download ImageNet weights for {arch} from {weights.url} "
                        f"({type(e).__name__}); fetch the file elsewhere and pass init_file=PATH") from None
    return unwrap_state_dict(sd)[0]


def init_state_dict(init: str, arch: str, width: float, init_file: str | None = None) -> dict | None:
    """``init`` = scratch | imagenet | PATH (an ``alp pretrain`` ``repr.pt`` or a compatible state dict).

    Returns the state dict for the backbone body, or None for scratch.
    """
    if init == "scratch":
        return None
    if init == "imagenet":
        return imagenet_state_dict(arch, width, init_file)
    if not Path(init).exists():
        raise UserError(f"--init {init!r} is neither scratch, imagenet nor an existing file")
    sd, meta = unwrap_state_dict(torch_load(init, "init checkpoint"))
    for key, want in (("arch", arch), ("width", width)):
        if key in meta and meta[key] is not None and meta[key] != want:
            raise UserError(f"{init} holds a {key}={meta[key]!r} backbone but the config says {key}={want!r}; "
                            f"pass model.{key}={meta[key]}")
    return sd


# What shapes the weights; the input pool is the downstream model's choice, kept from its config.
BACKBONE_META_KEYS = ("arch", "width", "norm")


def adopt_init_backbone(cfg, explicit: set[str] = frozenset()):
    """Take ``model.arch/width/norm`` from an init file's metadata (``alp pretrain``'s
    repr.pt records them), except keys the user set explicitly (``explicit``, e.g. ``{"width"}``),
    which stay and are checked strictly at load. Returns ``(config, notes on what changed)``:
    the typed config, checked again with the file's values when any was taken (so they are of
    the schema's types too)."""
    from alp.config import check_config, merge, typed

    cfg = typed(cfg)
    init = str(cfg.init)
    if init in ("scratch", "imagenet") or not Path(init).is_file():
        return cfg, []
    _, meta = unwrap_state_dict(torch_load(init, "init checkpoint"))
    notes, taken = [], {}
    for key in BACKBONE_META_KEYS:
        have = cfg.model.get(key)
        if key in cfg.model and key in meta and key not in explicit and meta[key] != have:
            notes.append(f"model.{key}={meta[key]} (from {init}; config had {have})")
            taken[key] = meta[key]
    return (check_config(merge(cfg, {"model": taken})) if taken else cfg), notes
