"""COCO box / mask AP50 (the paper's ObjDet and InstSeg metrics).

AP50 is COCO average precision at IoU 0.5 over area "all" and 100 detections per
image, reported in percent (0-100), as the paper's tables. Two interchangeable
back ends: ``pycocotools`` (the reference) and ``faster_coco_eval`` (a C++ port);
``tests/test_eval_metrics.py`` checks that they agree.

A category with no ground-truth instance in the evaluated images has no AP: it is
reported as ``None`` ("absent"), never as 0, and the mean AP50 is over the
categories present (as COCO's own summary does).
"""
from __future__ import annotations

import contextlib
import copy
import io
import warnings
from typing import Iterable

import numpy as np
import pycocotools.mask as mask_utils
from pycocotools.coco import COCO
from pycocotools.cocoeval import COCOeval

from alp.errors import UserError

BACKENDS = ("pycocotools", "faster_coco_eval")
IOU_TYPES = ("bbox", "segm")


def encode_masks(masks: np.ndarray) -> list[dict]:
    """Binary masks ``[N, H, W]`` (any dtype, nonzero = on) -> COCO RLEs with str counts."""
    if masks.shape[0] == 0:
        return []
    rles = mask_utils.encode(np.asfortranarray((masks > 0).astype(np.uint8).transpose(1, 2, 0)))  # [H, W, N]
    for r in rles:
        r["counts"] = r["counts"].decode("ascii")
    return rles


def xyxy_to_xywh(boxes: np.ndarray) -> np.ndarray:
    """``[N, 4]`` XYXY -> COCO's XYWH."""
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    return np.concatenate([boxes[:, :2], boxes[:, 2:] - boxes[:, :2]], axis=1)


def detections_to_coco(image_id: int, boxes, scores, labels, masks=None, mask_threshold: float = 0.5) -> list[dict]:
    """One image's predictions -> COCO result dicts.

    boxes ``[N, 4]`` XYXY pixels, scores ``[N]``, labels ``[N]`` category ids,
    masks ``[N, H, W]`` (or ``[N, 1, H, W]``) probabilities, thresholded at ``mask_threshold``.
    """
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    scores = np.asarray(scores, dtype=np.float64).reshape(-1)
    labels = np.asarray(labels).reshape(-1)
    out = [{"image_id": int(image_id), "category_id": int(c), "bbox": [float(v) for v in b], "score": float(s)}
           for b, s, c in zip(xyxy_to_xywh(boxes), scores, labels)]
    if masks is not None:
        masks = np.asarray(masks)
        if masks.ndim == 4:  # [N, 1, H, W] -> [N, H, W]
            masks = masks[:, 0]
        for det, rle in zip(out, encode_masks(masks >= mask_threshold)):
            det["segmentation"] = rle
    return out


def coco_from_images(images: Iterable[dict], categories: list[dict]) -> COCO:
    """A ground-truth COCO object from ``{"id", "height", "width", "boxes" [K,4] XYXY,
    "labels" [K], "masks" [K,H,W] (optional)}`` records (tests, and datasets without a ``.coco``)."""
    ds = {"images": [], "annotations": [], "categories": copy.deepcopy(categories)}
    ann_id = 1
    for img in images:
        ds["images"].append({"id": int(img["id"]), "height": int(img["height"]), "width": int(img["width"])})
        boxes = np.asarray(img["boxes"], dtype=np.float64).reshape(-1, 4)
        masks = img.get("masks")
        rles = encode_masks(np.asarray(masks)) if masks is not None else [None] * len(boxes)
        for box, label, rle in zip(xyxy_to_xywh(boxes), np.asarray(img["labels"]).reshape(-1), rles):
            ann = {"id": ann_id, "image_id": int(img["id"]), "category_id": int(label),
                   "bbox": [float(v) for v in box], "iscrowd": 0}
            if rle is not None:
                ann["segmentation"] = rle
                ann["area"] = float(mask_utils.area(rle))
            else:
                ann["area"] = float(box[2] * box[3])
            ds["annotations"].append(ann)
            ann_id += 1
    return coco_from_dict(ds)


def coco_from_dict(dataset: dict) -> COCO:
    coco = COCO()
    coco.dataset = dataset
    with contextlib.redirect_stdout(io.StringIO()):
        coco.createIndex()
    return coco


def _load_results(gt, detections: list[dict], make_empty):
    if not detections:
        return make_empty({"images": list(gt.dataset["images"]), "categories": list(gt.dataset["categories"]),
                           "annotations": []})
    with contextlib.redirect_stdout(io.StringIO()):
        # loadRes sets keys (id, area, iscrowd, bbox or segmentation) on each result dict and changes
        # nothing inside them, so a copy of each dict keeps the caller's list intact; a deepcopy of
        # 50,000 masks' RLEs was ~3 s of a 500-image evaluation.
        return gt.loadRes([dict(d) for d in detections])


def _evaluator(backend: str, gt: COCO, detections: list[dict], iou_type: str):
    if backend == "pycocotools":
        return COCOeval(gt, _load_results(gt, detections, coco_from_dict), iou_type)
    if backend == "faster_coco_eval":
        import faster_coco_eval

        fgt = faster_coco_eval.COCO(copy.deepcopy(gt.dataset))
        fdt = _load_results(fgt, detections, lambda d: faster_coco_eval.COCO(d))
        return faster_coco_eval.COCOeval_faster(fgt, fdt, iou_type, print_function=lambda *a, **k: None)
    raise UserError(f"unknown COCO evaluation backend {backend!r}; valid: {', '.join(BACKENDS)}")


def coco_ap50(gt: COCO, detections: list[dict], iou_type: str = "bbox", backend: str = "pycocotools",
              image_ids: Iterable[int] | None = None, bootstrap: int = 0, seed: int = 0) -> dict:
    """COCO evaluation of ``detections`` against ``gt`` at IoU 0.5.

    Returns ``{"ap50": float | None, "ap": float | None (IoU .50:.95),
    "per_category": {name: float | None}, "n_images": int, "n_detections": int}``, AP in percent.
    ``image_ids`` restricts the evaluation (default: every image of ``gt``). ``bootstrap`` > 0
    adds ``"ap50_ci95"``: the 2.5 and 97.5 percentiles of AP50 over that many resamples of the
    images with replacement (:func:`bootstrap_ap50`; pycocotools back end only).
    """
    if iou_type not in IOU_TYPES:
        raise UserError(f"unknown iou_type {iou_type!r}; valid: {', '.join(IOU_TYPES)}")
    if iou_type == "segm":
        # Match loadRes's mask branch: area from the mask, not from a box.
        detections = [{k: v for k, v in d.items() if k != "bbox"} for d in detections]
        missing = sum("segmentation" not in d for d in detections)
        if missing:
            raise UserError(f"{missing} detections have no 'segmentation' for mask AP")
    ids = sorted(int(i) for i in (image_ids if image_ids is not None else gt.getImgIds()))
    unknown = sorted(set(ids) - set(gt.getImgIds()))
    if unknown:
        raise UserError(f"image ids not in the ground truth: {unknown[:5]}")
    det_ids = {d["image_id"] for d in detections}
    stray = sorted(det_ids - set(ids))
    if stray:
        raise UserError(f"detections for images outside the evaluated set: {stray[:5]}")
    ev = _evaluator(backend, gt, detections, iou_type)
    ev.params.imgIds = ids
    with contextlib.redirect_stdout(io.StringIO()), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ev.evaluate()
        ev.accumulate()
    precision = np.asarray(ev.eval["precision"])  # [T iou, R recall, K cat, A area, M maxDets]
    iou_thrs = np.asarray(ev.params.iouThrs)
    t50 = int(np.argmin(np.abs(iou_thrs - 0.5)))
    area = list(ev.params.areaRngLbl).index("all")
    cat_ids = list(ev.params.catIds)
    names = {c["id"]: c["name"] for c in gt.dataset["categories"]}
    per_cat: dict[str, float | None] = {}
    per_cat_all: list[float] = []
    for k, cid in enumerate(cat_ids):
        p = precision[t50, :, k, area, -1]
        p = p[p > -1]
        per_cat[names.get(cid, str(cid))] = float(100 * p.mean()) if p.size else None
        pa = precision[:, :, k, area, -1]
        pa = pa[pa > -1]
        if pa.size:
            per_cat_all.append(float(pa.mean()))
    present = [v for v in per_cat.values() if v is not None]
    out = {
        "ap50": float(np.mean(present)) if present else None,
        "ap": float(100 * np.mean(per_cat_all)) if per_cat_all else None,
        "per_category": per_cat,
        "n_images": len(ids),
        "n_detections": len(detections),
    }
    if bootstrap and backend == "pycocotools":
        out["ap50_ci95"] = bootstrap_ap50(ev, t50, bootstrap, seed)
    return out


def _ap50_tables(ev) -> list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
    """Per category present: (score-sorted detections' image index, true positive, false
    positive, ground truths per image), from an evaluated pycocotools ``COCOeval``'s
    ``evalImgs`` at IoU 0.5, area "all", the last maxDets, exactly as its ``accumulate``
    orders them (each image's top detections, concatenated in image order, stable-sorted)."""
    p = ev.params
    t50 = int(np.argmin(np.abs(np.asarray(p.iouThrs) - 0.5)))
    a = list(p.areaRngLbl).index("all")
    n_img, n_area, max_det = len(p.imgIds), len(p.areaRng), p.maxDets[-1]
    tables = []
    for k in range(len(p.catIds)):
        imgs, scores, tp, fp = [], [], [], []
        gts = np.zeros(n_img, np.int64)
        for i in range(n_img):
            e = ev.evalImgs[k * n_area * n_img + a * n_img + i]
            if e is None:
                continue
            gts[i] = int(np.count_nonzero(np.asarray(e["gtIgnore"]) == 0))
            d = np.asarray(e["dtScores"])[:max_det]
            m = np.asarray(e["dtMatches"])[t50, :max_det]
            ig = np.asarray(e["dtIgnore"])[t50, :max_det].astype(bool)
            imgs.append(np.full(len(d), i))
            scores.append(d)
            tp.append((m > 0) & ~ig)
            fp.append((m == 0) & ~ig)
        if gts.sum() == 0:
            continue  # absent category: no AP, as in coco_ap50
        sc = np.concatenate(scores) if scores else np.zeros(0)
        order = np.argsort(-sc, kind="mergesort")
        cat = (lambda xs, dt: np.concatenate(xs)[order] if xs else np.zeros(0, dt))
        tables.append((cat(imgs, np.int64), cat(tp, bool), cat(fp, bool), gts))
    return tables


def _ap_weighted(img: np.ndarray, tp: np.ndarray, fp: np.ndarray, gts: np.ndarray, w: np.ndarray,
                 rec_thrs: np.ndarray) -> float | None:
    """COCO's 101-point interpolated AP of one category when image i counts ``w[i]`` times
    (a bootstrap resample); with every weight 1 it is ``COCOeval.accumulate``'s number."""
    npig = float(gts @ w)
    if npig == 0:
        return None
    dw = w[img]
    keep = dw > 0
    tps, fps = np.cumsum((tp * dw)[keep]), np.cumsum((fp * dw)[keep])
    if tps.size == 0:
        return 0.0
    rc = tps / npig
    pr = tps / np.maximum(tps + fps, np.spacing(1))
    pr = np.maximum.accumulate(pr[::-1])[::-1]  # precision made monotonic, as COCO does
    idx = np.searchsorted(rc, rec_thrs, side="left")
    q = np.where(idx < len(pr), pr[np.minimum(idx, len(pr) - 1)], 0.0)
    return float(q.mean())


def bootstrap_ap50(ev, t50: int | None = None, n: int = 1000, seed: int = 0) -> list[float] | None:
    """Per-image bootstrap 95 % interval ``[lo, hi]`` (percent) of mean AP50 over the categories
    present, from an evaluated pycocotools ``COCOeval``. pycocotools has no resampling, so this
    reweights its own per-image match tables (``evalImgs``) instead of re-running the matching:
    a resample draws the images with replacement, and each image's detections and ground truths
    count as often as it was drawn (tested: weights of 1 give ``accumulate``'s AP50 exactly).
    """
    tables = _ap50_tables(ev)
    if not tables:
        return None
    rec_thrs = np.asarray(ev.params.recThrs)
    n_img = len(ev.params.imgIds)
    rng = np.random.default_rng(seed)
    vals = []
    for _ in range(n):
        w = np.bincount(rng.integers(0, n_img, n_img), minlength=n_img).astype(np.float64)
        aps = [a for a in (_ap_weighted(*t, w, rec_thrs) for t in tables) if a is not None]
        if aps:
            vals.append(100 * float(np.mean(aps)))
    lo, hi = np.percentile(vals, [2.5, 97.5])
    return [float(lo), float(hi)]


def absent_categories(result: dict) -> list[str]:
    """Names of the categories a :func:`coco_ap50` result reports as absent."""
    return [name for name, ap in result["per_category"].items() if ap is None]
