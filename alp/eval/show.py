"""Pictures of datasets and predictions: instance overlays, depth panels, dataset grids.

Everything draws on a ``matplotlib.figure.Figure`` made without pyplot, so it uses
the Agg canvas, touches no global backend state, and works headless and in threads.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch
from matplotlib import colormaps
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle

from alp.fileio import atomic_path
from alp.protocol import CATEGORY_NAMES

# One fixed colour per category id (RGB in [0, 1]), so a class looks the same in every picture.
CATEGORY_COLORS: dict[int, tuple[float, float, float]] = {
    cid: tuple(float(c) for c in colormaps["tab10"](i)[:3]) for i, cid in enumerate(sorted(CATEGORY_NAMES))
}
_UNKNOWN_COLOR = (0.8, 0.8, 0.8)
MASK_ALPHA = 0.45

__all__ = ["render_dataset_grid", "overlay_instances", "depth_panel", "CATEGORY_COLORS"]


def _to_numpy(x: Any) -> np.ndarray | None:
    if x is None:
        return None
    if isinstance(x, torch.Tensor):
        return x.detach().cpu().numpy()
    return np.asarray(x)


def _image_hwc01(image: Any) -> np.ndarray:
    """Image as float32 [H, W, 3] in [0, 1], from a [3,H,W] tensor/array or an [H,W,3] uint8/float array."""
    a = _to_numpy(image)
    is_int = np.issubdtype(a.dtype, np.integer)
    # Tensors are CHW by convention; arrays are HWC unless the last axis cannot be channels.
    if a.ndim == 3 and a.shape[0] in (1, 3) and (isinstance(image, torch.Tensor) or a.shape[2] not in (1, 3)):
        a = np.transpose(a, (1, 2, 0))
    if a.ndim == 2:
        a = a[..., None]
    if a.shape[2] == 1:
        a = np.repeat(a, 3, axis=2)
    a = a.astype(np.float32)
    if is_int:
        a = a / 255.0
    return np.clip(a, 0.0, 1.0)


def overlay_instances(ax, image: Any, boxes: Any = None, labels: Any = None, masks: Any = None,
                      scores: Any = None, title: str | None = None, *, score_threshold: float = 0.0,
                      mask_threshold: float = 0.5) -> None:
    """Draw ``image`` on ``ax`` with instance masks (semi-transparent, per-category colour), boxes and names.

    Works for ground truth and for predictions alike.

    Args:
        ax: a matplotlib Axes.
        image: [3, H, W] float in [0, 1] (tensor or array) or [H, W, 3] uint8 / float.
        boxes: [K, 4] XYXY pixels, or None.
        labels: [K] category ids 1..8 (names from ``alp.protocol``), or None.
        masks: [K, H, W] or [K, 1, H, W] (Mask R-CNN output); binary, or probabilities
            thresholded at ``mask_threshold``. None draws no masks.
        scores: [K] confidences; if given, shown after the name and instances under
            ``score_threshold`` are left out.
        title: axes title.
    """
    img = _image_hwc01(image)
    h, w = img.shape[:2]
    boxes = _to_numpy(boxes)
    labels = _to_numpy(labels)
    masks = _to_numpy(masks)
    scores = _to_numpy(scores)
    k = max((len(x) for x in (boxes, labels, masks) if x is not None), default=0)
    keep = np.ones(k, dtype=bool)
    if scores is not None and k:
        keep = scores.reshape(-1)[:k] >= score_threshold

    def color(j: int) -> tuple[float, float, float]:
        return CATEGORY_COLORS.get(int(labels[j]), _UNKNOWN_COLOR) if labels is not None else _UNKNOWN_COLOR

    out = img.copy()
    if masks is not None and k:
        if masks.ndim == 4:
            masks = masks[:, 0]
        binm = masks > mask_threshold if masks.dtype.kind == "f" else masks.astype(bool)
        # Blend in numpy (one imshow) rather than one RGBA layer per instance: much faster for many masks.
        for j in np.flatnonzero(keep):
            m = binm[j]
            if m.shape != (h, w):
                continue
            out[m] = (1.0 - MASK_ALPHA) * out[m] + MASK_ALPHA * np.asarray(color(j), dtype=np.float32)
    ax.imshow(out, interpolation="nearest")
    fontsize = max(5.0, min(9.0, w / 40.0))
    for j in np.flatnonzero(keep):
        c = color(j)
        if boxes is not None:
            x1, y1, x2, y2 = (float(v) for v in boxes[j])
            ax.add_patch(Rectangle((x1, y1), x2 - x1, y2 - y1, fill=False, edgecolor=c, linewidth=1.0))
        else:
            x1, y1 = 0.0, 0.0
        if labels is not None:
            name = CATEGORY_NAMES.get(int(labels[j]), str(int(labels[j])))
            text = f"{name} {float(scores[j]):.2f}" if scores is not None else name
            ax.text(x1, y1, text, fontsize=fontsize, color="black", va="bottom", ha="left", clip_on=True,
                    bbox=dict(facecolor=c, alpha=0.8, pad=0.5, edgecolor="none"))
    ax.set_xlim(-0.5, w - 0.5)
    ax.set_ylim(h - 0.5, -0.5)
    ax.set_xticks([])
    ax.set_yticks([])
    if title:
        ax.set_title(title, fontsize=8)


def depth_panel(ax, depth_m: Any, vmax: float | None = None, title: str | None = None, *,
                colorbar: bool = True, cmap: str = "viridis"):
    """Draw a depth map [H, W] in metres on ``ax``; invalid pixels (0 / non-finite) are black.

    ``vmax`` defaults to the 99th percentile of valid depths (a few far pixels, e.g. sky
    clipped at 65.5 m, would otherwise flatten the rest). With ``colorbar``, a scale in metres is
    added beside the panel. Returns the matplotlib image (for a shared colorbar).
    """
    d = _to_numpy(depth_m).astype(np.float32)
    valid = np.isfinite(d) & (d > 0)
    if vmax is None:
        vmax = float(np.percentile(d[valid], 99)) if valid.any() else 1.0
    vmax = max(float(vmax), 1e-3)
    cm = colormaps[cmap].with_extremes(bad="black")
    im = ax.imshow(np.ma.masked_where(~valid, d), cmap=cm, vmin=0.0, vmax=vmax, interpolation="nearest")
    ax.set_xticks([])
    ax.set_yticks([])
    if title:
        ax.set_title(title, fontsize=8)
    if colorbar:
        cb = ax.figure.colorbar(im, ax=ax, fraction=0.046, pad=0.02)
        cb.set_label("m", fontsize=7)
        cb.ax.tick_params(labelsize=6)
    return im


def _resolve(dataset_or_dir) -> tuple[Any, list[int]]:
    """(CocoDataset, base indices) for a CocoDataset, a Subset of one, or a dataset dir."""
    from alp.data.coco import CocoDataset, load_dataset

    ds = dataset_or_dir
    if isinstance(ds, (str, os.PathLike)):
        ds = load_dataset(ds)
    if isinstance(ds, torch.utils.data.Subset):
        base, idx = ds.dataset, list(ds.indices)
        if not isinstance(base, CocoDataset):
            raise TypeError(f"render_dataset_grid needs a CocoDataset or a Subset of one, got Subset of "
                            f"{type(base).__name__}")
        return base, idx
    if not isinstance(ds, CocoDataset):
        raise TypeError(f"render_dataset_grid needs a CocoDataset, a Subset of one or a dir, got {type(ds).__name__}")
    return ds, list(range(len(ds)))


def render_dataset_grid(dataset_or_dir, out_png: str | os.PathLike, *, n: int = 16, cols: int = 4,
                        seed: int = 0) -> Path:
    """Write a PNG grid of ``n`` images picked at random (``seed``) from a dataset; return its path.

    Each cell is the RGB image with ground-truth masks, boxes and class names, and beside
    it the depth map (metres, with a scale). Cell titles give the scene and image id.
    The PNG is written atomically (:func:`alp.fileio.atomic_path`).
    """
    ds, indices = _resolve(dataset_or_dir)
    out_png = Path(out_png)
    rng = np.random.default_rng(seed)
    n = max(1, min(int(n), len(indices)))
    chosen = sorted(rng.choice(len(indices), size=n, replace=False).tolist())
    picks = [indices[i] for i in chosen]
    cols = max(1, min(int(cols), n))
    rows = (n + cols - 1) // cols
    show_depth = bool(getattr(ds, "load_depth", False))
    panels = 2 if show_depth else 1

    # Size cells from the first image's aspect so that wide frames do not get squashed.
    h0, w0 = ds.image_sizes()[picks[0]]
    cell_w = 3.2
    cell_h = cell_w * h0 / max(w0, 1) + 0.45
    fig = Figure(figsize=(cols * panels * cell_w * (1.1 if show_depth else 1.0), rows * cell_h), dpi=100)
    FigureCanvasAgg(fig)
    axes = fig.subplots(rows, cols * panels, squeeze=False)
    for ax in axes.flat:
        ax.set_axis_off()
    for cell, i in enumerate(picks):
        r, c = divmod(cell, cols)
        image, target = ds[i]
        meta = ds.metadata[i]
        scene = meta.get("scene") or "?"
        ax = axes[r, c * panels]
        ax.set_axis_on()
        overlay_instances(ax, image, target["boxes"], target["labels"], target["masks"],
                          title=f"{scene} #{target['image_id']}")
        if show_depth:
            dax = axes[r, c * panels + 1]
            dax.set_axis_on()
            depth_panel(dax, target["depth"], title="depth")
    fig.tight_layout()

    with atomic_path(out_png, mkdir=True) as tmp:
        fig.savefig(tmp, format="png")
    return out_png
