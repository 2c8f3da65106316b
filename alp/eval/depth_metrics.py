"""Depth metrics in metres over valid pixels (the paper's DepEst RMSE).

A pixel is valid where the ground truth is finite and > 0 (0 marks "no depth").
The set RMSE pools squared errors over every valid pixel of every image,
``sqrt(sum (pred - gt)^2 / n_valid)``, the paper's "square root of the mean squared
error"; the mean of per-image RMSEs is given beside it.
"""
from __future__ import annotations

import math

import torch


def valid_mask(target: torch.Tensor) -> torch.Tensor:
    return torch.isfinite(target) & (target > 0)


def depth_rmse(pred: torch.Tensor, target: torch.Tensor) -> float:
    """RMSE in metres of ``pred`` vs ``target`` (same shape) over valid target pixels; NaN if none."""
    acc = DepthAccumulator()
    acc.update(pred, target)
    return acc.result()["rmse"]


class DepthAccumulator:
    """Sums errors over images: ``update(pred [B,H,W] or [H,W], target same)`` then ``result()``."""

    def __init__(self) -> None:
        self.sq = 0.0
        self.abs = 0.0
        self.rel = 0.0
        self.n_pixels = 0
        self.n_images = 0
        self.per_image_rmse: list[float] = []

    @torch.no_grad()
    def update(self, pred: torch.Tensor, target: torch.Tensor) -> None:
        if pred.shape != target.shape:
            raise ValueError(f"depth prediction {tuple(pred.shape)} and target {tuple(target.shape)} differ in shape")
        if pred.dim() == 2:
            pred, target = pred[None], target[None]
        pred, target = pred.double().cpu(), target.double().cpu()
        for p, t in zip(pred, target):  # per image, [H, W]
            v = valid_mask(t)
            n = int(v.sum())
            self.n_images += 1
            if n == 0:
                continue
            err = p[v] - t[v]
            sq = float((err ** 2).sum())
            self.sq += sq
            self.abs += float(err.abs().sum())
            self.rel += float((err.abs() / t[v]).sum())
            self.n_pixels += n
            self.per_image_rmse.append(math.sqrt(sq / n))

    def result(self) -> dict:
        n = self.n_pixels
        nan = float("nan")
        return {
            "rmse": math.sqrt(self.sq / n) if n else nan,
            "rmse_image_mean": sum(self.per_image_rmse) / len(self.per_image_rmse) if self.per_image_rmse else nan,
            "mae": self.abs / n if n else nan,
            "abs_rel": self.rel / n if n else nan,
            "n_pixels": n,
            "n_images": self.n_images,
            "n_images_without_depth": self.n_images - len(self.per_image_rmse),
        }
