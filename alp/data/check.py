"""``alp check DATASET``: read every file of a dataset, decode every mask, check every box.

:class:`~alp.data.coco.CocoDataset` checks a directory's structure when it opens (the JSON,
ids, that files exist); this goes on to what it leaves to the first read: that each PNG
decodes at its stated size, and that each annotation's mask is non-empty, inside the image,
and agrees with its ``bbox`` and ``area``. All problems are listed, one line each.
"""
from __future__ import annotations

import os
from pathlib import Path

from tqdm import tqdm

from alp.data.coco import CocoDataset, box_problem, decode_segmentation, mask_problems
from alp.errors import UserError


def check_dataset(root: str | os.PathLike, progress: bool = True) -> dict:
    """Check the dataset at ``root``; returns ``{"images", "annotations", "problems": [str, ...]}``.

    A structural fault (what :class:`CocoDataset` refuses) raises UserError instead."""
    root = Path(root)
    ds = CocoDataset(root, load_depth=False)
    problems: list[str] = []
    n_anns = 0
    for i in tqdm(range(len(ds)), desc=f"check {root.name}", unit="img", disable=not progress):
        img = ds._images[ds.image_ids[i]]
        try:
            ds.load_rgb(i)
        except UserError as e:
            problems.append(str(e))
        if img.get("depth_file"):
            try:
                ds.load_depth_m(i)
            except UserError as e:
                problems.append(str(e))
        h, w = int(img["height"]), int(img["width"])
        for ann in ds.annotations(i):
            n_anns += 1
            problems += _check_annotation(ann, h, w)
    return {"images": len(ds), "annotations": n_anns, "problems": problems}


def _check_annotation(ann: dict, h: int, w: int) -> list[str]:
    where = f"annotation id {ann['id']} (image id {ann['image_id']})"
    out = []
    why = box_problem(ann, h, w)
    if why:
        out.append(f"{where}: {why}")
    try:
        mask = decode_segmentation(ann["segmentation"], h, w)
    except Exception as e:  # pycocotools raises TypeError/ValueError/... for a malformed RLE
        return out + [f"{where}: segmentation does not decode ({type(e).__name__}: {e})"]
    if mask.shape != (h, w):
        return out + [f"{where}: mask is {mask.shape[1]}x{mask.shape[0]}, image is {w}x{h}"]
    for why in mask_problems(ann, mask):
        if not (out and why.startswith("bbox")):  # one line for one bad box
            out.append(f"{where}: {why}")
    return out
