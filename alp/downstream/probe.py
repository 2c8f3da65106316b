"""Frozen probes: what a representation's features hold before any fine-tuning (``alp probe``).

alp's addition, not the paper's: the paper only fine-tunes. A probe freezes a backbone (a
``repr.pt``, or a random initialisation), extracts its features once and fits small heads
on them, so two representations can be compared in about a minute each, without the
seed-to-seed noise of a whole Mask R-CNN fine-tune:

- **depth**: a linear map (a 1x1 convolution) from the feature map, resized to a fixed low
  resolution ``features.size``, to depth in metres; fitted by ridge regression on the cells'
  valid-pixel mean depth (the strength picked by cross-validation on the fit set); scored as
  RMSE in metres at each image's full resolution (the prediction bilinearly upsampled),
  beside the RMSE of predicting the fit set's mean depth.
- **presence**: which of the eight categories an image holds: a multi-label logistic
  regression on the globally pooled features; scored as mean average precision.
- **semantic**: a coarse semantic map (background and the eight categories, from the
  instance masks) at ``features.size``: a softmax regression per cell; scored as mean IoU.

Features: the chosen ResNet stages (``layer1`` .. ``layer4``) of the backbone in eval mode,
each bilinearly resized to ``features.size`` and concatenated (``[C, h, w]``); their global
averages at native resolution, concatenated, for presence (``[C]``). Each channel is
standardised with the fit set's mean and std, so the regularisation means the same for
every representation. The fit set's features are held in memory (``images x C x h x w``
floats: 500 images of a width-0.125 ResNet-18 at 15x20, 112 channels, take 67 MB); the
scored sets stream through.

Deterministic given the config: the random initialisation draws from ``seed``, the held-out
images from ``data.split_seed``, and the heads are fitted by closed-form ridge regression
(depth) and full-batch L-BFGS (presence, semantic), which draw nothing.
"""
from __future__ import annotations

import datetime as _dt
import time
from pathlib import Path

import torch
import torch.nn as nn
import torch.nn.functional as F
from torch.utils.data import DataLoader, Dataset, Subset

from alp.config import typed
from alp.config_schema import Probe
from alp.errors import UserError
from alp.protocol import CATEGORY_NAMES, NUM_CLASSES

LAYERS = ("layer1", "layer2", "layer3", "layer4")  # torchvision's names of the ResNet stages
RANDOM_INITS = ("scratch", "random")               # a randomly initialised backbone, seeded
BACKBONE_KEYS = ("arch", "width", "norm", "input_pool")  # what a repr.pt's metadata decides
SEMANTIC_CLASSES = ("background", *(CATEGORY_NAMES[c] for c in sorted(CATEGORY_NAMES)))


# ----------------------------------------------------------------------------- metrics


def average_precision(scores: torch.Tensor, labels: torch.Tensor) -> float | None:
    """Average precision of ``scores`` ``[N]`` for binary ``labels`` ``[N]``; None without a positive.

    scikit-learn's ``average_precision_score`` definition, written here because neither it
    nor torchmetrics is a dependency of alp: ``AP = sum_n (R_n - R_{n-1}) P_n`` over the
    distinct score thresholds from the highest down, where ``P_n`` and ``R_n`` are precision
    and recall of the images scored at or above the ``n``-th threshold (tied scores enter
    together). No interpolation. ``tests/test_probe.py`` checks it against known answers.
    """
    scores, labels = scores.double().flatten(), labels.bool().flatten()
    n_pos = int(labels.sum())
    if n_pos == 0:
        return None
    order = torch.argsort(scores, descending=True, stable=True)
    s, y = scores[order], labels[order].double()
    tp, fp = torch.cumsum(y, 0), torch.cumsum(1 - y, 0)
    last = torch.ones_like(s, dtype=torch.bool)  # the last image of each run of tied scores
    last[:-1] = s[1:] != s[:-1]
    tp, fp = tp[last], fp[last]
    precision, recall = tp / (tp + fp), tp / n_pos
    gain = torch.diff(recall, prepend=torch.zeros(1, dtype=recall.dtype))
    return float((gain * precision).sum())


def iou_from_confusion(confusion: torch.Tensor) -> list[float | None]:
    """Per-class IoU ``TP / (TP + FP + FN)`` of a ``[K, K]`` confusion matrix (rows: truth,
    columns: prediction); None for a class neither present nor predicted."""
    c = confusion.double()
    tp = torch.diag(c)
    union = c.sum(0) + c.sum(1) - tp
    return [float(t / u) if u > 0 else None for t, u in zip(tp, union)]


def _mean(values) -> float | None:
    vals = [v for v in values if v is not None]
    return sum(vals) / len(vals) if vals else None


# ----------------------------------------------------------------------------- backbone


def probe_backbone(repr_: str, model: dict, *, explicit: set[str] = frozenset(), seed: int = 0
                   ) -> tuple[nn.Module, dict]:
    """The frozen backbone (eval mode, no gradients) and what it is.

    ``repr_``: a ``repr.pt`` (``alp pretrain`` or an SSL export: a state dict wrapped with its
    ``arch``/``width``/``norm``/``input_pool``) or a plain torchvision ResNet state dict; or
    ``scratch`` / ``random``: torchvision's random initialisation drawn from ``seed``.
    ``model``: ``arch``, ``width``, ``norm``, ``input_pool``; a ``repr.pt``'s metadata replaces
    them, except the keys in ``explicit`` (set by the user), which stay and must fit the weights.
    """
    from alp.models.load import load_body_state_dict, torch_load, unwrap_state_dict
    from alp.models.backbone import ARCHS, build_backbone

    model = {k: model[k] for k in BACKBONE_KEYS}
    sd, meta = None, {}
    if repr_ not in RANDOM_INITS:
        if not Path(repr_).is_file():
            raise UserError(f"REPR {repr_!r} is neither {' nor '.join(RANDOM_INITS)} nor an existing file")
        sd, meta = unwrap_state_dict(torch_load(repr_, "representation"))
        for k in BACKBONE_KEYS:
            if meta.get(k) is not None and k not in explicit:
                model[k] = meta[k]
    if model["arch"] not in ARCHS:
        raise UserError(f"model.arch={model['arch']!r}: the probes read ResNet stage maps; valid: {', '.join(ARCHS)}")
    torch.manual_seed(int(seed))
    # float(), bool(): width and input_pool may come from the repr.pt's metadata above, not the schema
    net = build_backbone(model["arch"], float(model["width"]), model["norm"], bool(model["input_pool"]))
    if sd is not None:
        load_body_state_dict(net.body, sd, what=f"representation {repr_}")
    net.eval().requires_grad_(False)
    info = {"repr": repr_ if repr_ in RANDOM_INITS else str(Path(repr_).resolve()), **model,
            "init": "random" if sd is None else "file",
            **{k: meta[k] for k in ("method", "scale", "frames", "update") if k in meta}}
    return net, info


# ----------------------------------------------------------------------------- features


def _batches(dataset: Dataset, batch_size: int, workers: int):
    from alp.data.transforms import collate

    return DataLoader(dataset, batch_size=batch_size, shuffle=False, num_workers=workers, collate_fn=collate)


def semantic_labels(target: dict, height: int, width: int) -> torch.Tensor:
    """A per-pixel class map ``[H, W]`` (0 background, 1..8 the categories) from instance masks;
    where masks overlap, the smaller instance wins (it is usually the one in front)."""
    out = torch.zeros(height, width, dtype=torch.int64)
    masks, labels = target["masks"], target["labels"]
    if len(labels):
        for j in torch.argsort(masks.flatten(1).sum(1), descending=True).tolist():
            out[masks[j].bool()] = int(labels[j])
    return out


@torch.inference_mode()
def _features(net: nn.Module, images, layers: list[int], size: tuple[int, int], device) -> tuple:
    """Images (a tuple of ``[3, H, W]``) -> maps ``[B, C, h, w]`` at ``size`` and pooled ``[B, C]``."""
    groups: dict[tuple, list[int]] = {}
    for i, im in enumerate(images):  # the backbone takes a stack: group images by size
        groups.setdefault(tuple(im.shape), []).append(i)
    maps, pooled = [None] * len(images), [None] * len(images)
    for idx in groups.values():
        stages = net.forward_maps(torch.stack([images[i] for i in idx]).to(device))
        chosen = [stages[k].float() for k in layers]
        m = torch.cat([F.interpolate(x, size=size, mode="bilinear", align_corners=False) for x in chosen], 1)
        p = torch.cat([x.mean(dim=(2, 3)) for x in chosen], 1)
        for j, i in enumerate(idx):
            maps[i], pooled[i] = m[j].cpu(), p[j].cpu()
    return torch.stack(maps), torch.stack(pooled)


def _targets(target: dict, size: tuple[int, int]) -> dict:
    """One image's probe targets at the probe grid ``size``: valid-pixel mean depth per cell
    and its valid-pixel count, the majority class per cell, and category presence."""
    depth = target["depth"]
    h, w = depth.shape
    valid = (depth > 0) & torch.isfinite(depth)
    d = torch.where(valid, depth, torch.zeros(()))
    count = F.adaptive_avg_pool2d(valid[None, None].float(), size)[0, 0]
    mean = F.adaptive_avg_pool2d(d[None, None], size)[0, 0] / count.clamp_min(1e-12)
    onehot = F.one_hot(semantic_labels(target, h, w), NUM_CLASSES + 1).permute(2, 0, 1).float()
    sem = F.adaptive_avg_pool2d(onehot[None], size)[0].argmax(0)
    present = torch.zeros(NUM_CLASSES, dtype=torch.bool)
    if len(target["labels"]):
        present[target["labels"] - 1] = True
    return {"depth": mean, "depth_weight": count * (h * w / (size[0] * size[1])), "semantic": sem,
            "presence": present, "depth_sum": float(d.double().sum()), "depth_count": int(valid.sum())}


def extract(net: nn.Module, dataset: Dataset, cfg: Probe, device, *, progress: bool = False, desc: str = "features"
            ) -> dict:
    """Features and targets of every image of ``dataset``, held in memory (the fit set).

    Returns ``maps [N, C, h, w]``, ``pooled [N, C']``, ``depth [N, h, w]`` (metres, per-cell
    mean over valid pixels), ``depth_weight [N, h, w]`` (valid pixels per cell), ``semantic
    [N, h, w]`` (class per cell), ``presence [N, 8]`` and ``mean_depth`` (metres, over all
    valid pixels).
    """
    from tqdm import tqdm

    fc = cfg.features
    size, layers = tuple(fc.size), [LAYERS.index(x) for x in fc.layers]
    out: dict[str, list] = {k: [] for k in ("maps", "pooled", "depth", "depth_weight", "semantic", "presence")}
    dsum, dcount = 0.0, 0
    for images, targets in tqdm(_batches(dataset, fc.batch_size, fc.workers), desc=desc,
                                disable=not progress, dynamic_ncols=True):
        maps, pooled = _features(net, images, layers, size, device)
        out["maps"].append(maps)
        out["pooled"].append(pooled)
        for t in targets:
            tt = _targets(t, size)
            for k in ("depth", "depth_weight", "semantic", "presence"):
                out[k].append(tt[k])
            dsum, dcount = dsum + tt["depth_sum"], dcount + tt["depth_count"]
    res = {k: torch.cat(v) if k in ("maps", "pooled") else torch.stack(v) for k, v in out.items()}
    res["mean_depth"] = dsum / dcount if dcount else float("nan")
    return res


# ----------------------------------------------------------------------------- heads


class Standardise:
    """Per-channel ``(x - mean) / std`` with the fit set's statistics (channel dim 1). The sums are
    taken in float64, a few images at a time, so no float64 copy of the fit set is made."""

    def __init__(self, x: torch.Tensor, chunk: int = 64):
        dims = [d for d in range(x.dim()) if d != 1]
        total = torch.zeros(x.shape[1], dtype=torch.float64)
        squares = torch.zeros_like(total)
        for part in x.split(chunk):
            part = part.double()
            total += part.sum(dim=dims)
            squares += (part * part).sum(dim=dims)
        n = x.numel() / x.shape[1]
        self.mean = total / n
        var = (squares / n - self.mean ** 2).clamp_min(0) * n / max(n - 1, 1)
        self.std = var.sqrt().clamp_min(1e-6)  # a dead channel (all zeros) stays zero

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        shape = [1, -1] + [1] * (x.dim() - 2)
        return (x.float() - self.mean.float().view(shape)) / self.std.float().view(shape)


def _rows(maps: torch.Tensor) -> torch.Tensor:
    """``[N, C, h, w]`` -> ``[N*h*w, C]``, one row per cell."""
    return maps.permute(0, 2, 3, 1).reshape(-1, maps.shape[1])


def _normal_equations(x: torch.Tensor, y: torch.Tensor, weight: torch.Tensor, chunk: int = 1 << 16) -> tuple:
    """``(A, b, s, total weight)`` of weighted least squares with a bias column: ``A = Xb^T W Xb``,
    ``b = Xb^T W y``, ``s = y^T W y``; sums, so those of disjoint row sets add up. In float64,
    ``chunk`` rows at a time (no float64 copy of ``x``)."""
    c = x.shape[1] + 1
    a, b = torch.zeros(c, c, dtype=torch.float64), torch.zeros(c, dtype=torch.float64)
    s = t = 0.0
    for i in range(0, len(x), chunk):
        xd, yd, wd = x[i:i + chunk].double(), y[i:i + chunk].double(), weight[i:i + chunk].double()
        xb = torch.cat([xd, torch.ones(len(xd), 1, dtype=xd.dtype)], 1)
        a += xb.T @ (xb * wd[:, None])
        b += xb.T @ (wd * yd)
        s, t = s + float((wd * yd * yd).sum()), t + float(wd.sum())
    return a, b, s, t


def _solve_ridge(a: torch.Tensor, b: torch.Tensor, total: float, ridge: float) -> torch.Tensor:
    reg = torch.full((a.shape[0],), float(ridge) * total, dtype=a.dtype)
    reg[-1] = 0.0  # the bias is not penalised
    return torch.linalg.solve(a + torch.diag(reg), b)


def fit_depth(x: torch.Tensor, y: torch.Tensor, weight: torch.Tensor, ridges: list[float], *,
              groups: torch.Tensor | None = None, folds: int = 5) -> tuple[torch.Tensor, dict]:
    """Weighted ridge regression ``y ~ x @ w[:-1] + w[-1]`` in closed form; returns ``(w [C + 1], info)``.

    ``x`` ``[P, C]`` standardised features, ``y`` ``[P]`` metres, ``weight`` ``[P]`` (valid pixels
    of each cell; 0 leaves the cell out). A ridge strength is per unit of total weight, so it
    means the same whatever the number of images. With several ``ridges``, the one of lowest
    ``folds``-fold cross-validated RMSE is used, the folds split by image (``groups`` ``[P]``:
    each row's image): a linear map from 100+ features fitted on a few dozen images
    extrapolates metres badly unless its strength suits the features, which differ from one
    representation to the next. Closed form rather than gradient steps: the exact optimum,
    deterministic, and each fold's error follows from the sums alone.
    """
    ridges = [float(r) for r in ridges]
    info: dict = {"ridge": ridges[0]}
    if len(ridges) > 1:
        if groups is None:
            raise ValueError("cross-validating the ridge needs groups (the image of each row)")
        fold_of = groups % int(folds)
        parts = [_normal_equations(x[fold_of == f], y[fold_of == f], weight[fold_of == f]) for f in range(folds)]
        a_all, b_all = sum(p[0] for p in parts), sum(p[1] for p in parts)
        t_all = sum(p[3] for p in parts)
        cv = {}
        for r in ridges:
            sq = 0.0
            for a, b, s, t in parts:  # held-out error: s - 2 w.b + w.A.w, with w fitted on the other folds
                w = _solve_ridge(a_all - a, b_all - b, t_all - t, r)
                sq += s - 2 * float(w @ b) + float(w @ a @ w)
            cv[r] = (max(sq, 0.0) / t_all) ** 0.5
        info = {"ridge": min(cv, key=cv.get), "cv_rmse": {f"{r:g}": v for r, v in cv.items()}, "folds": int(folds)}
    a, b, _, t = _normal_equations(x, y, weight)
    return _solve_ridge(a, b, t, info["ridge"]).float(), info


def _lbfgs(params: list[torch.Tensor], loss_fn, steps: int) -> None:
    opt = torch.optim.LBFGS(params, lr=1.0, max_iter=int(steps), history_size=20, line_search_fn="strong_wolfe",
                            tolerance_grad=1e-9, tolerance_change=1e-12)

    def closure():
        opt.zero_grad()
        loss = loss_fn()
        loss.backward()
        return loss

    opt.step(closure)


def fit_linear_classifier(x: torch.Tensor, y: torch.Tensor, classes: int, *, multilabel: bool, weight_decay: float,
                          steps: int, class_weight: torch.Tensor | None = None) -> nn.Linear:
    """A linear classifier ``[C] -> [classes]`` fitted by full-batch L-BFGS: logistic per class
    (``multilabel``, ``y`` ``[P, classes]`` in {0, 1}) or softmax (``y`` ``[P]`` class ids), with
    an L2 penalty ``weight_decay * |W|^2 / 2`` (bias free). Starts at zero: nothing is drawn."""
    head = nn.Linear(x.shape[1], classes)
    nn.init.zeros_(head.weight)
    nn.init.zeros_(head.bias)
    x = x.float()

    def loss_fn():
        logits = head(x)
        if multilabel:
            loss = F.binary_cross_entropy_with_logits(logits, y.float())
        else:
            loss = F.cross_entropy(logits, y, weight=class_weight)
        return loss + 0.5 * float(weight_decay) * head.weight.pow(2).sum()

    with torch.enable_grad():
        _lbfgs(list(head.parameters()), loss_fn, steps)
    return head.requires_grad_(False)


def balanced_weights(y: torch.Tensor, classes: int) -> torch.Tensor:
    """Class weights ``1 / sqrt(frequency)``, normalised to a frequency-weighted mean of 1: the
    background holds most cells, and without weights the head learns to predict only it.
    The square root softens the weights of classes seen in a handful of cells."""
    freq = torch.bincount(y.flatten(), minlength=classes).double()
    w = torch.where(freq > 0, 1 / freq.clamp_min(1).sqrt(), torch.zeros((), dtype=torch.float64))
    return (w / (w * freq).sum() * freq.sum()).float()


class Heads(nn.Module):
    """The fitted probes: standardisers and linear heads, applied to features of any image."""

    def __init__(self, fit: dict, cfg: Probe):
        super().__init__()
        self.cfg = cfg
        self.mean_depth = float(fit["mean_depth"])
        self.std_maps, self.std_pooled = Standardise(fit["maps"]), Standardise(fit["pooled"])
        self.depth = self.presence = self.semantic = None
        self.depth_fit: dict = {}
        maps = None
        if cfg.depth.enabled or cfg.semantic.enabled:
            maps = _rows(self.std_maps(fit["maps"]))
        if cfg.depth.enabled:
            h, w = fit["depth"].shape[-2:]
            groups = torch.arange(len(fit["depth"])).repeat_interleave(h * w)  # the image of each row
            self.depth, self.depth_fit = fit_depth(maps, fit["depth"].flatten(), fit["depth_weight"].flatten(),
                                                   cfg.depth.ridge, groups=groups, folds=cfg.depth.folds)
        if cfg.presence.enabled:
            pc = cfg.presence
            self.presence = fit_linear_classifier(self.std_pooled(fit["pooled"]), fit["presence"], NUM_CLASSES,
                                                  multilabel=True, weight_decay=pc.weight_decay, steps=pc.steps)
        if cfg.semantic.enabled:
            sc, y = cfg.semantic, fit["semantic"].flatten()
            cw = balanced_weights(y, NUM_CLASSES + 1) if sc.balanced else None
            self.semantic = fit_linear_classifier(maps, y, NUM_CLASSES + 1, multilabel=False, class_weight=cw,
                                                  weight_decay=sc.weight_decay, steps=sc.steps)

    @torch.no_grad()
    def predict(self, maps: torch.Tensor, pooled: torch.Tensor) -> dict:
        """Features ``[B, C, h, w]``, ``[B, C']`` -> ``depth [B, h, w]`` metres, ``presence [B, 8]``
        scores, ``semantic [B, h, w]`` classes (the heads that are enabled)."""
        b, _, h, w = maps.shape
        out = {}
        x = _rows(self.std_maps(maps)) if self.depth is not None or self.semantic is not None else None
        if self.depth is not None:
            out["depth"] = (x @ self.depth[:-1] + self.depth[-1]).view(b, h, w)
        if self.presence is not None:
            out["presence"] = torch.sigmoid(self.presence(self.std_pooled(pooled)))
        if self.semantic is not None:
            out["semantic"] = self.semantic(x).argmax(1).view(b, h, w)
        return out


# ----------------------------------------------------------------------------- scoring


class Scorer:
    """Accumulates the probes' scores over images: ``update(pred, targets)``, then ``result()``."""

    def __init__(self, heads: Heads):
        from alp.eval.depth_metrics import DepthAccumulator

        self.heads = heads
        self.depth, self.baseline = DepthAccumulator(), DepthAccumulator()
        self.scores: list[torch.Tensor] = []
        self.present: list[torch.Tensor] = []
        self.confusion = torch.zeros(NUM_CLASSES + 1, NUM_CLASSES + 1, dtype=torch.int64)
        self.n_images = 0

    def update(self, pred: dict, targets) -> None:
        size = tuple(self.heads.cfg.features.size)
        for i, t in enumerate(targets):
            self.n_images += 1
            gt = t["depth"]
            if "depth" in pred:  # scored at the image's own resolution, as `alp evaluate` scores depth
                full = F.interpolate(pred["depth"][i][None, None], size=gt.shape, mode="bilinear",
                                     align_corners=False)[0, 0]
                self.depth.update(full, gt)
                self.baseline.update(torch.full_like(gt, self.heads.mean_depth), gt)
            if "presence" in pred or "semantic" in pred:
                tt = _targets(t, size)
                if "presence" in pred:
                    self.scores.append(pred["presence"][i])
                    self.present.append(tt["presence"])
                if "semantic" in pred:
                    k = NUM_CLASSES + 1
                    self.confusion += torch.bincount(tt["semantic"].flatten() * k + pred["semantic"][i].flatten(),
                                                     minlength=k * k).view(k, k)

    def result(self) -> dict:
        out: dict = {"n_images": self.n_images}
        if self.heads.depth is not None:
            d = self.depth.result()
            out["depth"] = {"rmse": d["rmse"], "rmse_mean_baseline": self.baseline.result()["rmse"],
                            "mae": d["mae"], "abs_rel": d["abs_rel"], "fit_mean_depth": self.heads.mean_depth,
                            "n_pixels": d["n_pixels"]}
        if self.heads.presence is not None:
            scores, present = torch.stack(self.scores), torch.stack(self.present)
            ap = {CATEGORY_NAMES[c + 1]: average_precision(scores[:, c], present[:, c]) for c in range(NUM_CLASSES)}
            out["presence"] = {"map": _mean(ap.values()), "ap_per_category": ap,
                               "positives_per_category": {CATEGORY_NAMES[c + 1]: int(present[:, c].sum())
                                                          for c in range(NUM_CLASSES)},
                               "n_categories_scored": sum(v is not None for v in ap.values())}
        if self.heads.semantic is not None:
            iou = dict(zip(SEMANTIC_CLASSES, iou_from_confusion(self.confusion)))
            c = self.confusion.double()
            out["semantic"] = {"miou": _mean(iou.values()), "miou_objects": _mean(list(iou.values())[1:]),
                               "iou_per_class": iou, "pixel_accuracy": float(torch.diag(c).sum() / c.sum()),
                               "cells_per_class": dict(zip(SEMANTIC_CLASSES, c.sum(1).long().tolist()))}
        return out


def score(net: nn.Module, heads: Heads, dataset: Dataset, cfg: Probe, device, *, progress: bool = False,
          desc: str = "score") -> dict:
    """The probes' scores on every image of ``dataset`` (streamed: nothing is held but the sums)."""
    from tqdm import tqdm

    fc = cfg.features
    size, layers = tuple(fc.size), [LAYERS.index(x) for x in fc.layers]
    scorer = Scorer(heads)
    for images, targets in tqdm(_batches(dataset, fc.batch_size, fc.workers), desc=desc,
                                disable=not progress, dynamic_ncols=True):
        maps, pooled = _features(net, images, layers, size, device)
        scorer.update(heads.predict(maps, pooled), targets)
    if scorer.n_images != len(dataset):
        raise RuntimeError(f"scored {scorer.n_images} of {len(dataset)} images")
    return scorer.result()


# ----------------------------------------------------------------------------- the whole probe


def split_holdout(dataset, fraction: float, seed: int) -> tuple[list[int], list[int]]:
    """Indices ``(fit, held_out)`` of ``dataset`` (a CocoDataset): a share ``fraction`` of its
    image ids drawn with ``seed``, the same for every representation probed on the same data."""
    n = len(dataset)
    n_out = int(round(n * float(fraction)))
    if fraction > 0 and n_out == 0:
        n_out = 1
    if n - n_out < 2:
        raise UserError(f"data.holdout={fraction} leaves {n - n_out} of {n} images to fit the probes on; "
                        "valid: a smaller share or more images")
    ids = torch.tensor(dataset.image_ids)
    perm = torch.randperm(n, generator=torch.Generator().manual_seed(int(seed)))
    held = set(ids[perm[:n_out]].tolist())
    fit = [i for i, iid in enumerate(dataset.image_ids) if iid not in held]
    return fit, [i for i, iid in enumerate(dataset.image_ids) if iid in held]


def run_probe(cfg: Probe | dict, repr_: str, data: str, evals: dict[str, str] | None = None, *,
              explicit: set[str] = frozenset(), progress: bool = False) -> dict:
    """Probe ``repr_`` (a ``repr.pt`` path, ``scratch`` or ``random``) as ``cfg`` (a resolved
    ``probe`` config, typed; a dict is checked into one) says: fit the heads on ``data`` less its held-out share, score them on the
    held-out share (``"holdout"``) and on each dataset of ``evals`` (name -> dataset dir).

    Returns the record ``alp probe`` writes: metrics per scored set, the backbone, the data,
    image counts, seconds per phase, config and code version.
    """
    from alp.data.coco import CocoDataset
    from alp.downstream.device import resolve_device, set_threads
    from alp.provenance import code_version

    t0 = time.perf_counter()
    cfg = typed(cfg)
    set_threads(cfg.torch_threads)
    device = resolve_device(cfg.device)
    evals = dict(evals or {})
    if "holdout" in evals:
        raise UserError("--eval name 'holdout' is taken by the held-out share of --data; choose another name")
    dataset = CocoDataset(data, load_depth=True)
    others = {name: CocoDataset(path, load_depth=True) for name, path in evals.items()}  # checked before the work
    fit_idx, held_idx = split_holdout(dataset, cfg.data.holdout, cfg.data.split_seed)
    if cfg.data.max_fit_images:
        fit_idx = fit_idx[:cfg.data.max_fit_images]
    net, info = probe_backbone(repr_, cfg.model.to_dict(), explicit=explicit, seed=cfg.seed)
    net.to(device)
    seconds = {}
    t = time.perf_counter()
    fit = extract(net, Subset(dataset, fit_idx), cfg, device, progress=progress, desc="features (fit set)")
    seconds["features"] = time.perf_counter() - t
    t = time.perf_counter()
    heads = Heads(fit, cfg)
    seconds["fit"] = time.perf_counter() - t
    feature_dims = {"maps": int(fit["maps"].shape[1]), "pooled": int(fit["pooled"].shape[1])}
    del fit
    t = time.perf_counter()
    metrics = {}
    if held_idx:
        metrics["holdout"] = score(net, heads, Subset(dataset, held_idx), cfg, device, progress=progress,
                                   desc="score holdout")
    for name, ds in others.items():
        metrics[name] = score(net, heads, ds, cfg, device, progress=progress, desc=f"score {name}")
    seconds["score"] = time.perf_counter() - t
    seconds["total"] = time.perf_counter() - t0
    return {
        "task": "probe", "repr": info["repr"], "backbone": info, "data": str(Path(data).resolve()),
        "eval": {name: str(Path(p).resolve()) for name, p in evals.items()},
        "n_images": {"fit": len(fit_idx), "holdout": len(held_idx), **{k: len(v) for k, v in others.items()}},
        "feature_dims": feature_dims, "depth_fit": heads.depth_fit, "metrics": metrics, "seconds": seconds,
        "device": str(device),
        "torch_threads": torch.get_num_threads(),
        "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "code_version": code_version(), "config": cfg.to_dict(),
    }


def summary_line(record: dict) -> str:
    """One line per scored set: depth RMSE (and the mean-depth baseline), presence mAP, semantic mIoU."""
    parts = []
    for name, m in record["metrics"].items():
        bits = []
        if "depth" in m:
            bits.append(f"depth RMSE {m['depth']['rmse']:.3f} m (mean {m['depth']['rmse_mean_baseline']:.3f})")
        if "presence" in m:
            v = m["presence"]["map"]
            bits.append(f"presence mAP {'—' if v is None else f'{100 * v:.1f}'}")
        if "semantic" in m:
            v = m["semantic"]["miou"]
            bits.append(f"semantic mIoU {'—' if v is None else f'{100 * v:.1f}'}")
        parts.append(f"{name} ({m['n_images']} images): " + ", ".join(bits))
    return "; ".join(parts)
