"""The project's dataset format: COCO instances JSON with RLE masks, plus depth.

Every collector writes through :class:`CocoWriter` (``writer``, with its ``journal``);
training and evaluation read through :class:`CocoDataset` (``dataset``); the file names,
the JSON encoding and the codecs of masks, boxes and depth are in ``format``, whose
docstring shows a dataset directory.
"""
from alp.data.coco.dataset import CocoDataset, collate_fn, load_dataset
from alp.data.coco.format import (ANNOTATIONS, DEPTH_DIR, DEPTH_MAX_MM, DEPTH_SCALE, FORMAT, METADATA, RGB_DIR,
                                  STATUS, VALID_CATEGORY_IDS, box_problem, decode_segmentation, depth_to_mm,
                                  encode_mask, mask_bbox, mask_problems, mm_to_depth)
from alp.data.coco.journal import JOURNAL, read_journal, stored_info
from alp.data.coco.writer import CocoWriter

__all__ = [
    "CocoWriter", "CocoDataset", "load_dataset", "collate_fn", "encode_mask", "decode_segmentation",
    "mask_bbox", "box_problem", "mask_problems", "depth_to_mm", "mm_to_depth", "FORMAT", "stored_info",
    "read_journal", "ANNOTATIONS", "METADATA", "STATUS", "JOURNAL", "RGB_DIR", "DEPTH_DIR", "DEPTH_SCALE",
    "DEPTH_MAX_MM", "VALID_CATEGORY_IDS",
]
