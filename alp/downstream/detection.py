"""Object detection + instance segmentation: torchvision Mask R-CNN with an FPN over ``M_repr``.

The backbone body is ``alp.models.backbone.build_resnet_body`` (resnet18/34/50, any
width), so ``model.backbone.body`` has plain torchvision ResNet keys and an ``alp
pretrain`` export (``repr.pt``) loads into it strictly. 9 classes: background + the
protocol's 8 categories (ids 1..8, ``alp.protocol.NUM_CLASSES``).
"""
from __future__ import annotations

import time
import warnings
from collections import Counter

import torch
import torch.nn as nn
from torch.utils.data import DataLoader, Dataset, Subset
from torchvision.models.detection import MaskRCNN
from torchvision.models.detection.anchor_utils import AnchorGenerator
from torchvision.models.detection.backbone_utils import BackboneWithFPN
from torchvision.models.detection.faster_rcnn import FastRCNNPredictor, TwoMLPHead
from torchvision.models.detection.mask_rcnn import MaskRCNNHeads, MaskRCNNPredictor
from torchvision.ops.feature_pyramid_network import LastLevelMaxPool
from torchvision.ops.misc import FrozenBatchNorm2d

from alp.config import typed
from alp.config_schema import Detect
from alp.data.transforms import collate, random_hflip
from alp.errors import UserError
from alp.eval.coco_eval import absent_categories, coco_ap50, coco_from_images, detections_to_coco
from alp.models.backbone import Backbone, build_resnet_body
from alp.downstream.roi_align import FastBackwardMultiScaleRoIAlign
from alp.downstream.loader import base_dataset
from alp.downstream.weights import init_state_dict
from alp.models.load import load_body_state_dict
from alp.protocol import COCO_CATEGORIES, NUM_CLASSES

STAGES = {"layer1": "0", "layer2": "1", "layer3": "2", "layer4": "3"}


def freeze_batchnorm(module: nn.Module) -> nn.Module:
    """Replace every BatchNorm2d by a FrozenBatchNorm2d holding its statistics (detectron2's default)."""
    for name, child in module.named_children():
        if isinstance(child, nn.BatchNorm2d):
            frozen = FrozenBatchNorm2d(child.num_features, eps=child.eps)
            frozen.weight.copy_(child.weight.detach())
            frozen.bias.copy_(child.bias.detach())
            frozen.running_mean.copy_(child.running_mean)
            frozen.running_var.copy_(child.running_var)
            setattr(module, name, frozen)
        else:
            freeze_batchnorm(child)
    return module


def build_maskrcnn(arch: str = "resnet50", width: float = 1.0, norm: str = "bn", *, num_classes: int = NUM_CLASSES + 1,
                   fpn_channels: int = 256, box_head_dim: int = 1024, mask_head_channels: int = 256,
                   anchor_sizes=(16, 32, 64, 128, 256), aspect_ratios=(0.5, 1.0, 2.0), min_size: int = 256,
                   max_size: int = 341, roi_backward: str = "matmul", **kwargs) -> MaskRCNN:
    """Mask R-CNN + FPN over an (optionally thin) ResNet body; ``kwargs`` go to torchvision's MaskRCNN.

    Inputs are RGB in [0, 1]; the model's transform normalises with the ImageNet mean/std
    (as :class:`alp.models.backbone.Backbone`) and resizes to ``min_size``/``max_size``.
    ``anchor_sizes`` has one size per FPN level (P2..P6). ``roi_backward``:
    ``"matmul"`` pools with torchvision's RoIAlign but takes its CPU gradient from
    :mod:`alp.downstream.roi_align` (1.7-5x faster, equal up to float rounding); ``"torchvision"``
    keeps torchvision's own backward.
    """
    try:
        body = build_resnet_body(arch, width, norm)
    except ValueError as e:
        raise UserError(str(e)) from None
    backbone = BackboneWithFPN(body, return_layers=STAGES, in_channels_list=list(body.stage_channels),
                               out_channels=fpn_channels, extra_blocks=LastLevelMaxPool())
    anchors = AnchorGenerator(tuple((int(s),) for s in anchor_sizes), (tuple(float(a) for a in aspect_ratios),) * 5)
    model = MaskRCNN(
        backbone, num_classes=None, min_size=min_size, max_size=max_size,
        image_mean=list(Backbone.MEAN), image_std=list(Backbone.STD), rpn_anchor_generator=anchors,
        box_head=TwoMLPHead(fpn_channels * 7 * 7, box_head_dim),
        box_predictor=FastRCNNPredictor(box_head_dim, num_classes),
        mask_head=MaskRCNNHeads(fpn_channels, [mask_head_channels] * 4, 1),
        mask_predictor=MaskRCNNPredictor(mask_head_channels, mask_head_channels, num_classes),
        **kwargs)
    if roi_backward != "torchvision":
        heads = model.roi_heads
        heads.box_roi_pool = FastBackwardMultiScaleRoIAlign.like(heads.box_roi_pool)
        heads.mask_roi_pool = FastBackwardMultiScaleRoIAlign.like(heads.mask_roi_pool)
    return model


def body_of(model: MaskRCNN) -> nn.Module:
    """The ResNet body inside Mask R-CNN (keys ``conv1.weight``, ``layer1.0.bn1.weight``...)."""
    return model.backbone.body


def maskrcnn_from_config(cfg: Detect | dict, load_init: bool = True) -> MaskRCNN:
    """Build from a ``detect`` config (typed; a dict, e.g. a model file's, is checked into one);
    with ``load_init`` load ``cfg.init`` into the body."""
    cfg = typed(cfg)
    # every field, a default included (a model.pt saved before issue 31 lacks roi_backward);
    # the rpn_* counts that are null: torchvision's defaults
    m = {k: v for k, v in cfg.model.model_dump().items() if v is not None}
    arch, width, norm, frozen = m.pop("arch"), m.pop("width"), m.pop("norm"), m.pop("frozen_bn")
    model = build_maskrcnn(arch, width, norm, **m)
    if load_init:
        sd = init_state_dict(cfg.init, arch, width, cfg.init_file)
        if sd is not None:
            load_body_state_dict(body_of(model), sd, what=f"init {cfg.init}")
    if frozen:
        freeze_batchnorm(body_of(model))
    return model


# ----------------------------------------------------------------------------- data


def _image_id(target) -> int:
    return int(torch.as_tensor(target["image_id"]).reshape(-1)[0])


def prepare_batch(batch, device: torch.device, flip_prob: float = 0.0, generator: torch.Generator | None = None):
    """A collated ``(images, targets)`` batch -> lists on ``device``, randomly mirrored,
    with degenerate boxes (zero width or height) dropped; keys Mask R-CNN does not use are removed."""
    images, targets = batch
    out_i, out_t = [], []
    for img, tgt in zip(images, targets):
        img, tgt = random_hflip(img, tgt, flip_prob, generator)
        boxes = tgt["boxes"].reshape(-1, 4).float()
        keep = (boxes[:, 2] > boxes[:, 0]) & (boxes[:, 3] > boxes[:, 1])
        t = {"boxes": boxes[keep].to(device), "labels": tgt["labels"][keep].to(device).long(),
             "masks": tgt["masks"][keep].to(device, torch.uint8)}
        out_i.append(img.to(device))
        out_t.append(t)
    return out_i, out_t


def detection_loss(model: MaskRCNN, batch, device: torch.device, flip_prob: float = 0.5) -> dict:
    images, targets = prepare_batch(batch, device, flip_prob)
    parts = model(images, targets)
    return {"loss": sum(parts.values()), **parts, "n_images": len(images)}


def _labels_per_item(dataset: Dataset) -> list[list[int]]:
    """Category ids of each item of ``dataset``, from its annotations where it has them (no image read)."""
    base, indices = dataset, list(range(len(dataset)))
    while isinstance(base, Subset):  # map subset indices down to the base dataset's
        indices = [base.indices[i] for i in indices]
        base = base.dataset
    if hasattr(base, "annotations"):
        return [[a["category_id"] for a in base.annotations(i)] for i in indices]
    return [base[i][1]["labels"].tolist() for i in indices]


def category_counts(dataset: Dataset) -> Counter:
    """Instances per category id in ``dataset``."""
    return Counter(int(c) for labels in _labels_per_item(dataset) for c in labels)


def drop_empty(dataset: Dataset) -> Dataset:
    """The items of ``dataset`` with at least one instance (detectron2's FILTER_EMPTY_ANNOTATIONS);
    all of them, with a warning, when none has one."""
    keep = [i for i, labels in enumerate(_labels_per_item(dataset)) if labels]
    if not keep:
        warnings.warn("no training image holds a labelled instance: the detector can only learn background",
                      stacklevel=2)
        return dataset
    return Subset(dataset, keep)


def warn_missing_categories(dataset: Dataset, what: str = "training data") -> list[str]:
    counts = category_counts(dataset)
    missing = [c["name"] for c in COCO_CATEGORIES if counts.get(c["id"], 0) == 0]
    if missing:
        warnings.warn(f"{what} has no instances of: {', '.join(missing)}; their AP will be reported as absent",
                      stacklevel=2)
    return missing


# ----------------------------------------------------------------------------- evaluation


@torch.inference_mode()
def predict(model: MaskRCNN, images: list[torch.Tensor], device: torch.device) -> list[dict]:
    """Images ``[3, H, W]`` in [0, 1] -> per image ``boxes`` XYXY, ``scores``, ``labels``,
    ``masks`` ``[N, 1, H, W]`` probabilities, on the CPU, in input pixel coordinates."""
    model.eval()
    outs = model([im.to(device) for im in images])
    return [{k: v.cpu() for k, v in o.items()} for o in outs]


@torch.inference_mode()
def evaluate_detection(model: MaskRCNN, dataset: Dataset, device: torch.device, *, batch_size: int = 4,
                       workers: int = 0, backend: str = "pycocotools", progress: bool = False,
                       bootstrap: int = 1000) -> dict:
    """Box and mask AP50 of ``model`` on every image of ``dataset``, with per-image bootstrap
    95 % intervals over ``bootstrap`` resamples (0: none).

    Ground truth is the dataset's own COCO file (``.coco``) where it has one, else its targets.
    Raises if the number of images evaluated differs from ``len(dataset)``.
    """
    from tqdm import tqdm

    if len(dataset) == 0:
        raise UserError("the evaluation dataset has no images")
    t0 = time.perf_counter()
    loader = DataLoader(dataset, batch_size=batch_size, shuffle=False, num_workers=workers, collate_fn=collate)
    base = base_dataset(dataset)
    gt = getattr(base, "coco", None)
    records, dets, ids = [], [], []
    for images, targets in tqdm(loader, disable=not progress, desc="evaluate", dynamic_ncols=True):
        for image, target, out in zip(images, targets, predict(model, list(images), device)):
            iid = _image_id(target)
            ids.append(iid)
            dets += detections_to_coco(iid, out["boxes"].numpy(), out["scores"].numpy(), out["labels"].numpy(),
                                       out["masks"].numpy())
            if gt is None:
                h, w = image.shape[-2:]
                records.append({"id": iid, "height": h, "width": w, "boxes": target["boxes"].numpy(),
                                "labels": target["labels"].numpy(), "masks": target["masks"].numpy()})
    if len(ids) != len(dataset) or len(set(ids)) != len(ids):
        raise RuntimeError(f"evaluated {len(ids)} images ({len(set(ids))} distinct ids) but the dataset has "
                           f"{len(dataset)}: refusing to report metrics on a partial set")
    if gt is None:
        gt = coco_from_images(records, COCO_CATEGORIES)
    infer_s = time.perf_counter() - t0
    box = coco_ap50(gt, dets, "bbox", backend, image_ids=ids, bootstrap=bootstrap)
    segm = coco_ap50(gt, dets, "segm", backend, image_ids=ids, bootstrap=bootstrap)
    absent = absent_categories(box)
    if absent:
        warnings.warn(f"no ground-truth instances of {', '.join(absent)} in the evaluated images: "
                      "their AP50 is reported as absent (null)", stacklevel=3)  # 3: past inference_mode's wrapper
    seconds = time.perf_counter() - t0
    return {
        "n_images": len(ids),
        "box_ap50": box["ap50"], "mask_ap50": segm["ap50"],
        "box_ap": box["ap"], "mask_ap": segm["ap"],
        "box_ap50_per_category": box["per_category"], "mask_ap50_per_category": segm["per_category"],
        "absent_categories": absent,
        "n_detections": len(dets),
        "seconds": seconds, "inference_seconds": infer_s,
        "seconds_per_1000_images": 1000 * seconds / len(ids),
        "backend": backend,
        # per-image bootstrap 95 % intervals (pycocotools back end; docs/stage2.md)
        "bootstrap": {"box_ap50": box.get("ap50_ci95"), "mask_ap50": segm.get("ap50_ci95"), "resamples": bootstrap},
    }


# ----------------------------------------------------------------------------- training


def finetune_detection(cfg: Detect | dict, run_dir, dataset: Dataset, *, resume: bool = False,
                       progress: bool = True) -> dict:
    """Train Mask R-CNN on ``dataset`` as ``cfg`` (a resolved ``detect`` config) says; files in ``run_dir``.

    The checkpoint kept as ``model.pt`` is the one with the best box AP50 on a slice
    (``train.val_fraction``) held out of ``dataset``; the evaluation splits are never seen.
    With ``train.filter_empty`` the images without instances are left out of training.
    """
    from alp.downstream.device import resolve_device
    from alp.downstream.loader import split_train_val
    from alp.downstream.loop import fit, fit_options
    from alp.downstream.schedule import build_scheduler

    cfg = typed(cfg)
    tc = cfg.train
    device = resolve_device(cfg.device)
    torch.manual_seed(tc.seed)
    train, val = split_train_val(dataset, tc.val_fraction, tc.seed, tc.val_max_images)
    warn_missing_categories(train)
    if tc.filter_empty:
        train = drop_empty(train)  # the validation slice keeps its empty images, as the eval sets do
    model = maskrcnn_from_config(cfg, load_init=not resume)
    params = [p for p in model.parameters() if p.requires_grad]
    optimizer = torch.optim.SGD(params, lr=tc.lr, momentum=tc.momentum, weight_decay=tc.weight_decay)
    scheduler = build_scheduler(optimizer, tc)
    ec = cfg.eval

    def validate(m):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # absent classes in a small slice are expected
            return evaluate_detection(m, val, device, batch_size=ec.batch_size, backend=ec.backend)

    return fit(model, optimizer, scheduler, lambda m, b: detection_loss(m, b, device, tc.hflip),
               run_dir=run_dir, config=cfg.to_dict(), device=device, validate_fn=validate if val is not None else None,
               score_key="box_ap50", resume=resume, progress=progress, task="detect",
               **fit_options(tc, train, collate, tc.max_steps))
