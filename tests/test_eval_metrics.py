"""COCO AP50 and depth RMSE on tiny synthetic data with known answers."""
import math

import numpy as np
import pytest
import torch

from alp.envs.categories import COCO_CATEGORIES
from alp.eval.coco_eval import BACKENDS, coco_ap50, coco_from_images, detections_to_coco
from alp.eval.depth_metrics import DepthAccumulator, depth_rmse

H, W = 40, 60


def box_mask(box):
    m = np.zeros((H, W), np.uint8)
    x1, y1, x2, y2 = (int(v) for v in box)
    m[y1:y2, x1:x2] = 1
    return m


def gt_images():
    """Three images; categories 1, 2, 3 present, 4-6 absent."""
    specs = [
        [((2, 2, 16, 12), 1), ((30, 10, 44, 30), 2)],
        [((10, 5, 24, 25), 1)],
        [((40, 2, 54, 20), 3), ((5, 20, 19, 38), 2)],
    ]
    out = []
    for i, objs in enumerate(specs):
        boxes = np.array([b for b, _ in objs], np.float64)
        out.append({"id": i, "height": H, "width": W, "boxes": boxes, "labels": np.array([c for _, c in objs]),
                    "masks": np.stack([box_mask(b) for b, _ in objs])})
    return out


def dets_from(images, dx=0.0, score=0.9):
    dets = []
    for img in images:
        boxes = img["boxes"] + np.array([dx, 0, dx, 0])
        masks = np.stack([box_mask(b) for b in boxes]).astype(np.float32)
        dets += detections_to_coco(img["id"], boxes, np.full(len(boxes), score), img["labels"], masks)
    return dets


@pytest.mark.parametrize("backend", BACKENDS)
def test_ground_truth_against_itself_is_100(backend):
    imgs = gt_images()
    gt = coco_from_images(imgs, COCO_CATEGORIES)
    for iou_type in ("bbox", "segm"):
        r = coco_ap50(gt, dets_from(imgs), iou_type, backend)
        assert r["ap50"] == pytest.approx(100.0)
        assert r["per_category"]["barrel"] == pytest.approx(100.0)
        # absent classes are reported as absent, not 0
        assert r["per_category"]["lamp"] is None and r["per_category"]["medkit"] is None
        assert r["n_images"] == 3


@pytest.mark.parametrize("backend", BACKENDS)
def test_no_predictions_gives_zero(backend):
    gt = coco_from_images(gt_images(), COCO_CATEGORIES)
    for iou_type in ("bbox", "segm"):
        r = coco_ap50(gt, [], iou_type, backend)
        assert r["ap50"] == 0.0
        assert r["per_category"]["column"] == 0.0
        assert r["per_category"]["corpse"] is None


@pytest.mark.parametrize("backend", BACKENDS)
def test_iou_threshold_is_one_half(backend):
    # Boxes 14 px wide, shifted right: IoU = (14 - dx) / (14 + dx) (same height).
    imgs = gt_images()
    gt = coco_from_images(imgs, COCO_CATEGORIES)
    assert coco_ap50(gt, dets_from(imgs, dx=6.0), "bbox", backend)["ap50"] == 0.0  # IoU 0.4
    assert coco_ap50(gt, dets_from(imgs, dx=6.0), "segm", backend)["ap50"] == 0.0
    assert coco_ap50(gt, dets_from(imgs, dx=3.5), "bbox", backend)["ap50"] == pytest.approx(100.0)  # IoU 0.6


def test_wrong_class_and_ranking():
    imgs = gt_images()
    gt = coco_from_images(imgs, COCO_CATEGORIES)
    dets = dets_from(imgs)
    for d in dets:
        d["category_id"] = 6  # every detection in the wrong class
    r = coco_ap50(gt, dets, "bbox")
    assert r["ap50"] == 0.0 and r["per_category"]["medkit"] is None  # medkit has predictions but no truth


def test_backends_agree_on_noisy_detections():
    rng = np.random.default_rng(0)
    imgs = []
    for i in range(12):
        k = int(rng.integers(1, 5))
        x1 = rng.uniform(0, W - 20, k)
        y1 = rng.uniform(0, H - 15, k)
        boxes = np.stack([x1, y1, x1 + rng.uniform(5, 20, k), y1 + rng.uniform(5, 15, k)], 1).round()
        imgs.append({"id": i, "height": H, "width": W, "boxes": boxes, "labels": rng.integers(1, 7, k),
                     "masks": np.stack([box_mask(b) for b in boxes])})
    gt = coco_from_images(imgs, COCO_CATEGORIES)
    dets = []
    for img in imgs:
        n = len(img["boxes"]) + 3
        src = img["boxes"][rng.integers(0, len(img["boxes"]), n)]
        boxes = np.clip(src + rng.normal(0, 3, src.shape), 0, [W, H, W, H])
        boxes[:, 2:] = np.maximum(boxes[:, 2:], boxes[:, :2] + 1)
        labels = np.where(rng.random(n) < 0.8, img["labels"][rng.integers(0, len(img["labels"]), n)],
                          rng.integers(1, 7, n))
        masks = np.stack([box_mask(b.round()) for b in boxes]).astype(np.float32)
        dets += detections_to_coco(img["id"], boxes, rng.random(n), labels, masks)
    for iou_type in ("bbox", "segm"):
        a = coco_ap50(gt, dets, iou_type, "pycocotools")
        b = coco_ap50(gt, dets, iou_type, "faster_coco_eval")
        assert 0 < a["ap50"] < 100
        assert a["ap50"] == pytest.approx(b["ap50"], abs=1e-6)
        assert a["ap"] == pytest.approx(b["ap"], abs=1e-6)
        for name in a["per_category"]:
            if a["per_category"][name] is None:
                assert b["per_category"][name] is None
            else:
                assert a["per_category"][name] == pytest.approx(b["per_category"][name], abs=1e-6)


def test_image_ids_restrict_the_evaluation():
    imgs = gt_images()
    gt = coco_from_images(imgs, COCO_CATEGORIES)
    # perfect on image 0 only; evaluating image 0 alone gives 100, all images less
    dets = dets_from(imgs[:1])
    assert coco_ap50(gt, dets, "bbox", image_ids=[0])["ap50"] == pytest.approx(100.0)
    assert coco_ap50(gt, dets, "bbox")["ap50"] < 100.0


def test_depth_rmse_by_hand():
    pred = torch.tensor([[1.0, 2.0], [3.0, 4.0]])
    gt = torch.tensor([[1.0, 0.0], [5.0, 4.0]])  # 0 = invalid: the 2.0 is not scored
    assert depth_rmse(pred, gt) == pytest.approx(math.sqrt(4 / 3))
    assert math.isnan(depth_rmse(pred, torch.zeros(2, 2)))


def test_depth_accumulator_pools_pixels():
    acc = DepthAccumulator()
    acc.update(torch.tensor([[2.0, 2.0]]), torch.tensor([[1.0, 1.0]]))  # 2 px, error 1
    acc.update(torch.tensor([[1.0, 9.0, 9.0, 9.0]]), torch.tensor([[4.0, 0.0, 0.0, 0.0]]))  # 1 px, error 3
    acc.update(torch.ones(1, 3), torch.zeros(1, 3))  # no valid pixel: counted, not scored
    r = acc.result()
    assert r["rmse"] == pytest.approx(math.sqrt((1 + 1 + 9) / 3))
    assert r["rmse_image_mean"] == pytest.approx((1 + 3) / 2)
    assert r["mae"] == pytest.approx(5 / 3)
    assert (r["n_images"], r["n_pixels"], r["n_images_without_depth"]) == (3, 3, 1)


@pytest.mark.parametrize("backend", BACKENDS)
def test_evaluation_leaves_the_detections_as_given(backend):
    """loadRes writes ids and areas into the result dicts it gets: the caller's detections must
    come back unchanged (they are copied, dict by dict), so evaluating them again, or as the other
    IoU type, gives the same numbers."""
    import copy
    imgs = gt_images()
    gt = coco_from_images(imgs, COCO_CATEGORIES)
    dets = dets_from(imgs, dx=6.0, score=0.95) + dets_from(imgs)  # misses ranked above the hits
    before = copy.deepcopy(dets)
    first = {t: coco_ap50(gt, dets, t, backend) for t in ("bbox", "segm")}
    assert dets == before and 0 < first["bbox"]["ap50"] < 100
    assert {t: coco_ap50(gt, dets, t, backend) for t in ("segm", "bbox")} == first


def _synthetic_eval(n_images: int, seed: int):
    """Ground truth and scored detections for ``n_images`` 100x100 images (a unit test of the
    metric's arithmetic: boxes near, off or missing the truth, two categories)."""
    from alp.eval.coco_eval import coco_from_images, detections_to_coco

    rng = np.random.default_rng(seed)
    cats = [{"id": 1, "name": "a"}, {"id": 2, "name": "b"}]
    recs, dets = [], []
    for i in range(1, n_images + 1):
        k = int(rng.integers(1, 4))
        xy = rng.uniform(0, 60, (k, 2))
        boxes = np.concatenate([xy, xy + rng.uniform(10, 40, (k, 2))], 1)
        labels = rng.integers(1, 3, k)
        recs.append({"id": i, "height": 100, "width": 100, "boxes": boxes, "labels": labels})
        jitter = rng.normal(0, 4, boxes.shape) * (rng.random((k, 1)) < 0.7)  # 30 % exact, the rest moved
        keep = rng.random(k) < 0.8
        extra = np.concatenate([xy[:1] + 30, xy[:1] + 45], 1)
        dets += detections_to_coco(i, np.concatenate([(boxes + jitter)[keep], extra]),
                                   rng.random(int(keep.sum()) + 1), np.concatenate([labels[keep], [1]]))
    return coco_from_images(recs, cats), dets


def test_bootstrap_reweighting_with_unit_weights_gives_pycocotools_ap50():
    """Known answer: the bootstrap's reweighted AP with every image once is accumulate()'s AP50,
    per category, to float precision; and the 95 % interval brackets the point estimate."""
    import contextlib, io

    from pycocotools.cocoeval import COCOeval

    from alp.eval.coco_eval import _ap50_tables, _ap_weighted, coco_ap50

    gt, dets = _synthetic_eval(60, 0)
    res = coco_ap50(gt, dets, "bbox", bootstrap=300)
    ev = COCOeval(gt, gt.loadRes([dict(d) for d in dets]), "bbox")
    with contextlib.redirect_stdout(io.StringIO()):
        ev.evaluate()
    tables = _ap50_tables(ev)
    w = np.ones(60)
    ours = [100 * _ap_weighted(*t, w, np.asarray(ev.params.recThrs)) for t in tables]
    assert np.allclose(ours, [res["per_category"]["a"], res["per_category"]["b"]], atol=1e-9)
    lo, hi = res["ap50_ci95"]
    assert lo < res["ap50"] < hi and hi - lo > 1.0


def test_bootstrap_interval_narrows_with_four_times_the_images():
    """The same kind of data, 4x the images: the interval's width about halves (1/sqrt(n))."""
    from alp.eval.coco_eval import coco_ap50

    widths = []
    for n in (50, 200):
        gt, dets = _synthetic_eval(n, 1)
        lo, hi = coco_ap50(gt, dets, "bbox", bootstrap=400)["ap50_ci95"]
        widths.append(hi - lo)
    assert 0.3 < widths[1] / widths[0] < 0.75, widths
