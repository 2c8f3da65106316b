"""Batching and the one augmentation of the labelled datasets' items, shared by the
downstream tasks (detection, depth) and the fine-tuning benchmark.

An item is ``(image, target)`` as :class:`alp.data.coco.CocoDataset` returns it: image
float ``[3, H, W]``; target with ``boxes`` ``[K, 4]`` XYXY pixels, ``masks`` ``[K, H, W]``,
``labels`` ``[K]`` and, with depth loaded, ``depth`` ``[H, W]`` metres.
"""
from __future__ import annotations

from typing import Sequence

import torch


def collate(batch: Sequence[tuple]) -> tuple:
    """``[(img, tgt), ...] -> ((img, ...), (tgt, ...))``: no stacking, since images and
    targets may differ in size (torchvision's detection models take lists)."""
    return tuple(zip(*batch))


def hflip(image: torch.Tensor, target: dict) -> tuple[torch.Tensor, dict]:
    """Mirror an image ``[3, H, W]`` and its boxes (XYXY), masks ``[K, H, W]`` and depth ``[H, W]``."""
    w = image.shape[-1]
    t = dict(target)
    if "boxes" in t:
        b = t["boxes"].clone()
        b[:, [0, 2]] = w - t["boxes"][:, [2, 0]]
        t["boxes"] = b
    for key in ("masks", "depth"):
        if key in t:
            t[key] = t[key].flip(-1)
    return image.flip(-1), t


def random_hflip(image: torch.Tensor, target: dict, prob: float,
                 generator: torch.Generator | None = None) -> tuple[torch.Tensor, dict]:
    """:func:`hflip` with probability ``prob``. Draws one number from ``generator`` (torch's
    global one if None) only when ``prob > 0``, so ``prob=0`` leaves the random stream alone."""
    if prob > 0 and float(torch.rand((), generator=generator)) < prob:
        return hflip(image, target)
    return image, target
