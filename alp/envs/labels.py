"""Labels from a ViZDoom state: instance masks, categories, boxes and metric depth.

Identity comes from ``label.object_id`` (stable across frames), never from the buffer
value, which ViZDoom reassigns every frame. Categories come from the thing class
(``label.object_name``) through the protocol's table. Masks that are tiny or sparse are
dropped as the paper's collector did, and boxes are recomputed tight around the kept
mask rather than taken from ViZDoom's box, which includes hidden parts (#419).
"""
from __future__ import annotations

import numpy as np

from alp.protocol import MAP_UNITS_PER_METRE, MIN_BOX_SIDE, MIN_FILL, category_of  # noqa: F401

# Depth buffer units to metres. ViZDoom's depth is the renderer's scale, about 14 units
# per 100 map units (maintainer, ViZDoom #192), i.e. 1 unit = 100/14 map units; Doom's
# scale is about 32 map units per metre. tests/test_env.py checks the constant against
# ray casts on the map geometry.
DEPTH_UNIT_MAP_UNITS = 100.0 / 14.0
DEPTH_TO_METRES = DEPTH_UNIT_MAP_UNITS / MAP_UNITS_PER_METRE  # about 0.223 m per depth unit
# 255 means "beyond range" on the uint8 buffer: not a valid depth.
DEPTH_INVALID = 255
# Labels-buffer value of floor and ceiling pixels (ViZDoom >= 1.1.8). ViZDoom's depth is
# not metric on these flats: it is several times too small and wraps around near the
# camera (seen: 1, 0, then 194 on the bottom rows), so flats are marked invalid and depth
# is supervised and scored on walls and things only.
FLAT_LABEL = 1


def depth_metres(depth_buffer: np.ndarray, labels_buffer: np.ndarray | None = None) -> np.ndarray:
    """uint8 [H, W] -> float32 [H, W] metres, 0 where invalid (out of range, or a flat)."""
    # Multiplying by the validity mask is several times faster than a boolean-mask
    # assignment or a lookup table, and this runs every step.
    d = depth_buffer.astype(np.float32)
    d *= np.float32(DEPTH_TO_METRES)
    valid = depth_buffer != DEPTH_INVALID
    if labels_buffer is not None:
        valid &= labels_buffer != FLAT_LABEL
    d *= valid
    return d


def tight_box(mask: np.ndarray) -> tuple[int, int, int, int] | None:
    """[H, W] bool -> (x, y, w, h) in pixels, inclusive of the edge pixels; None if empty."""
    ys = np.flatnonzero(mask.any(axis=1))
    if len(ys) == 0:
        return None
    xs = np.flatnonzero(mask.any(axis=0))
    return int(xs[0]), int(ys[0]), int(xs[-1] - xs[0] + 1), int(ys[-1] - ys[0] + 1)


def keep_mask(mask: np.ndarray, box: tuple[int, int, int, int], min_side: float = MIN_BOX_SIDE,
              min_fill: float = MIN_FILL) -> bool:
    """The protocol's rule: drop if a box side is under ``min_side`` of the image side, or
    fewer than ``min_fill`` of the box pixels are on the mask."""
    h_img, w_img = mask.shape
    x, y, w, h = box
    if w < min_side * w_img or h < min_side * h_img:
        return False
    return mask[y:y + h, x:x + w].sum() >= min_fill * w * h


def instance_labels(labels_buffer: np.ndarray, labels, min_side: float = MIN_BOX_SIDE,
                    min_fill: float = MIN_FILL) -> tuple[np.ndarray, list[dict]]:
    """ViZDoom labels -> (instances int32 [H, W], objects).

    ``instances`` is 0 on background and ``object_id + 1`` on kept objects; each object
    is ``{"object_id", "category_id", "thing", "bbox": [x, y, w, h]}``.
    """
    instances = np.zeros(labels_buffer.shape, dtype=np.int32)
    objects: list[dict] = []
    for lab in labels:
        cat = category_of(lab.object_name)
        if cat is None:
            continue
        # Only look inside ViZDoom's box (plus a pixel) instead of the whole frame.
        x0, y0 = max(int(lab.x) - 1, 0), max(int(lab.y) - 1, 0)
        x1 = min(int(lab.x + lab.width) + 2, labels_buffer.shape[1])
        y1 = min(int(lab.y + lab.height) + 2, labels_buffer.shape[0])
        if x1 <= x0 or y1 <= y0:
            continue
        sub = labels_buffer[y0:y1, x0:x1] == lab.value  # the mask, inside the box only
        box = tight_box(sub)
        if box is None:
            continue
        bx, by, bw, bh = box
        box = (bx + x0, by + y0, bw, bh)
        if bw < min_side * labels_buffer.shape[1] or bh < min_side * labels_buffer.shape[0] or \
                sub.sum() < min_fill * bw * bh:  # keep_mask's rule, on the crop
            continue
        instances[y0:y1, x0:x1][sub] = lab.object_id + 1
        objects.append({"object_id": int(lab.object_id), "category_id": cat, "thing": lab.object_name,
                        "bbox": list(box)})
    return instances, objects
