"""The dataset format: file names, the JSON encoding, and the codecs of masks, boxes and depth.

A dataset directory looks like this::

    rgb/000000.png          RGB uint8 PNG, [H, W, 3]
    depth/000000.png        16-bit grayscale PNG, depth in millimetres (uint16, 0 = invalid)
    annotations.json        COCO instances (images, annotations, categories, info)
    metadata.json           one dict per image: image_id, file_name, scene, pose, seed, ...
    status.json             {"complete": bool, "images": n, "expected_images": N|null, "format": "alp-coco-1"}
    journal.jsonl           only while the dataset is being written (alp.data.coco.journal)

Masks are COCO compressed RLE (pycocotools); boxes ``[x, y, w, h]`` in pixels; depth is
stored as integer millimetres in uint16.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
from pycocotools import mask as mask_util

from alp.protocol import CATEGORY_NAMES

FORMAT = "alp-coco-1"
ANNOTATIONS = "annotations.json"
METADATA = "metadata.json"
STATUS = "status.json"
RGB_DIR = "rgb"
DEPTH_DIR = "depth"
# Depth is stored as integer millimetres in uint16, so 65.535 m is the farthest depth kept.
DEPTH_SCALE = 1000.0
DEPTH_MAX_MM = 65535
VALID_CATEGORY_IDS = frozenset(CATEGORY_NAMES)


# ----------------------------------------------------------------------------- JSON

def json_default(obj: Any) -> Any:
    # Collectors hand us numpy scalars and arrays in meta (poses, seeds); JSON needs builtins.
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.floating):
        return float(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (Path,)):
        return str(obj)
    if isinstance(obj, (set, frozenset)):
        return sorted(obj)
    raise TypeError(f"value of type {type(obj).__name__} is not JSON serializable")


def dumps(obj: Any) -> str:
    """One compact JSON line, numpy values as builtins, no NaN (the journal's and the status's encoding)."""
    return json.dumps(obj, default=json_default, separators=(",", ":"), allow_nan=False)


def one_line(e: BaseException) -> str:
    """The first line of an exception's message (its type name if it has none), for one-line errors."""
    s = str(e).strip().splitlines()
    return s[0] if s else type(e).__name__


# ----------------------------------------------------------------------------- masks, boxes, depth

def encode_mask(mask: np.ndarray) -> dict:
    """COCO compressed RLE of a binary mask [H, W] (any dtype; nonzero = inside).

    Returns ``{"size": [H, W], "counts": str}`` (counts decoded to utf-8 so it is JSON).
    """
    rle = mask_util.encode(np.asfortranarray(mask.astype(np.uint8)))
    rle["counts"] = rle["counts"].decode("utf-8")
    return rle


def decode_segmentation(seg: Any, height: int, width: int) -> np.ndarray:
    """Binary mask uint8 [H, W] of a COCO segmentation: compressed RLE, uncompressed RLE or polygons.

    Datasets written by CocoWriter hold compressed RLE; the other forms are accepted so
    that a COCO file from another tool can be read too.
    """
    if isinstance(seg, dict):
        if isinstance(seg.get("counts"), list):  # uncompressed RLE
            seg = mask_util.frPyObjects(seg, height, width)
        m = mask_util.decode(seg)
    elif isinstance(seg, list):  # polygons
        rles = mask_util.frPyObjects(seg, height, width)
        m = mask_util.decode(mask_util.merge(rles))
    else:
        raise ValueError(f"unsupported segmentation of type {type(seg).__name__}")
    return m.astype(np.uint8)


def mask_bbox(mask: np.ndarray) -> list[int] | None:
    """Tight box ``[x, y, w, h]`` in pixels of a binary mask [H, W]; None if the mask is empty.

    ``w`` and ``h`` count pixels, so a one-pixel mask has ``w == h == 1``.
    """
    rows = np.flatnonzero(mask.any(axis=1))
    if rows.size == 0:
        return None
    cols = np.flatnonzero(mask.any(axis=0))
    y0, y1 = int(rows[0]), int(rows[-1])
    x0, x1 = int(cols[0]), int(cols[-1])
    return [x0, y0, x1 - x0 + 1, y1 - y0 + 1]


def box_problem(ann: dict, height: int, width: int) -> str | None:
    """What is wrong with an annotation's ``bbox`` on its own, or None: cheap (no mask is
    decoded), for a whole dataset at the start of a fine-tune. A box must be four finite
    numbers ``[x, y, w, h]`` with ``w, h > 0``, inside the ``width x height`` image."""
    box = ann.get("bbox")
    try:
        x, y, w, h = (float(v) for v in box)
    except (TypeError, ValueError):
        return f"bbox {box!r} is not four numbers [x, y, width, height]"
    if not all(np.isfinite([x, y, w, h])):
        return f"bbox {box} is not finite"
    if w <= 0 or h <= 0:
        return f"bbox {box} has a non-positive {'width' if w <= 0 else 'height'}"
    eps = 1e-3
    if x < -eps or y < -eps or x + w > width + eps or y + h > height + eps:
        return f"bbox {box} reaches outside the {width}x{height} image"
    return None


def mask_problems(ann: dict, mask: np.ndarray) -> list[str]:
    """What is wrong between an annotation and its decoded ``mask`` [H, W]: the mask is empty,
    its box is not the ``bbox``, its pixel count is not the ``area``."""
    box = mask_bbox(mask)
    if box is None:
        return ["mask is empty"]
    out = []
    given = [round(float(v), 3) for v in ann["bbox"]]
    if given != [float(v) for v in box]:
        out.append(f"bbox {given} does not fit its mask (whose box is {box})")
    if "area" in ann and int(round(float(ann["area"]))) != int(mask.sum()):
        out.append(f"area {ann['area']} but the mask has {int(mask.sum())} pixels")
    return out


def depth_to_mm(depth_m: np.ndarray) -> np.ndarray:
    """Depth in metres float [H, W] -> uint16 millimetres [H, W].

    0 or non-finite or negative -> 0 (invalid); valid depths are rounded to the
    nearest mm, clipped to [1, 65535] (a valid sub-mm depth must not turn invalid).
    """
    d = np.asarray(depth_m, dtype=np.float64)
    valid = np.isfinite(d) & (d > 0)
    mm = np.zeros(d.shape, dtype=np.uint16)
    mm[valid] = np.clip(np.rint(d[valid] * DEPTH_SCALE), 1, DEPTH_MAX_MM).astype(np.uint16)
    return mm


def mm_to_depth(mm: np.ndarray) -> np.ndarray:
    """uint16 millimetres [H, W] -> float32 metres [H, W] (0 stays 0 = invalid)."""
    return (np.asarray(mm).astype(np.float32) / np.float32(DEPTH_SCALE)).astype(np.float32)
