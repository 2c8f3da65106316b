"""The reader of a dataset directory: :class:`CocoDataset` (a torch ``Dataset``) and :func:`load_dataset`.

The directory is validated when it opens, so that a bad file is reported once, by name,
instead of failing deep inside a training loop.
"""
from __future__ import annotations

import contextlib
import io
import json
import os
from pathlib import Path
from typing import Callable, Iterable

import numpy as np
import torch
from PIL import Image, UnidentifiedImageError

from alp.data.coco.format import (ANNOTATIONS, METADATA, STATUS, VALID_CATEGORY_IDS, box_problem,
                                  decode_segmentation, mask_problems, mm_to_depth, one_line)
from alp.data.coco.journal import JOURNAL, journal_images
from alp.data.transforms import collate as collate_fn
from alp.errors import UserError
from alp.protocol import CATEGORY_NAMES


def _read_json(path: Path, kind: type = dict, expected: str = ""):
    """A JSON object (or list, with ``kind=list``) from ``path``, or a one-line UserError naming the file."""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise UserError(f"{path} is not valid JSON: {one_line(e)}") from None
    if not isinstance(data, kind):
        raise UserError(f"{path} must hold a JSON {'object' if kind is dict else 'list'}{expected}")
    return data


class CocoDataset(torch.utils.data.Dataset):
    """A dataset directory written by :class:`CocoWriter` (or any COCO instances file with that layout).

    ``CocoDataset(root, *, load_depth=True, transforms=None, min_images=1)``

    The directory is validated at construction; any problem raises
    :class:`alp.errors.UserError` naming the bad file. PNGs are read lazily.

    ``ds[i]`` returns ``(image, target)``:

    * ``image``: float32 tensor [3, H, W] in [0, 1].
    * ``target["boxes"]``: float32 [K, 4], XYXY pixels (``x2 = x + w``).
    * ``target["labels"]``: int64 [K], category ids 1..8.
    * ``target["masks"]``: uint8 [K, H, W] in {0, 1}.
    * ``target["depth"]``: float32 [H, W], metres, 0 = invalid (only if ``load_depth``).
    * ``target["image_id"]``: int; ``target["area"]``: float32 [K] (mask pixels);
      ``target["iscrowd"]``: int64 [K]; ``target["object_ids"]``: int64 [K] (simulator identity, -1 if unknown).

    ``transforms``, if given, is called as ``image, target = transforms(image, target)``.
    Items are ordered by image id.
    """

    def __init__(self, root: str | os.PathLike, *, load_depth: bool = True,
                 transforms: Callable | None = None, min_images: int = 1):
        self.root = Path(root)
        self.load_depth = load_depth
        self.transforms = transforms
        self._coco = None
        root = self.root
        if not root.is_dir():
            raise UserError(f"dataset dir {root} does not exist" if not root.exists()
                            else f"dataset path {root} is not a directory")

        self.status = self._check_status()
        ann_path = root / ANNOTATIONS
        if not ann_path.exists():
            raise UserError(f"dataset {root} has no {ANNOTATIONS} ({ann_path}); is it a dataset dir?")
        data = _read_json(ann_path, dict, " with images/annotations/categories")
        missing = [k for k in ("images", "annotations", "categories") if not isinstance(data.get(k), list)]
        if missing:
            raise UserError(f"{ann_path} lacks the list(s) {', '.join(missing)}")
        self._data = data

        images: dict[int, dict] = {}
        for n, img in enumerate(data["images"]):
            lacks = [k for k in ("id", "file_name", "width", "height") if k not in img] if isinstance(img, dict) \
                else ["(not an object)"]
            if lacks:
                raise UserError(f"{ann_path}: images[{n}] lacks {', '.join(lacks)}")
            if img["id"] in images:
                raise UserError(f"{ann_path}: image id {img['id']} appears twice")
            images[img["id"]] = img
            rgb = root / img["file_name"]
            if not rgb.is_file():
                raise UserError(f"image file {rgb} listed in {ann_path} (image id {img['id']}) is missing")
            if load_depth:
                if not img.get("depth_file"):
                    raise UserError(f"{ann_path}: image id {img['id']} has no depth_file; "
                                    f"pass load_depth=False to read RGB only")
                dp = root / img["depth_file"]
                if not dp.is_file():
                    raise UserError(f"depth file {dp} listed in {ann_path} (image id {img['id']}) is missing")

        anns_by_image: dict[int, list[dict]] = {i: [] for i in images}
        for n, ann in enumerate(data["annotations"]):
            lacks = [k for k in ("id", "image_id", "category_id", "bbox", "segmentation")
                     if k not in ann] if isinstance(ann, dict) else ["(not an object)"]
            if lacks:
                raise UserError(f"{ann_path}: annotations[{n}] lacks {', '.join(lacks)}")
            if ann["image_id"] not in images:
                raise UserError(f"{ann_path}: annotation id {ann['id']} refers to unknown image_id {ann['image_id']}")
            if ann["category_id"] not in VALID_CATEGORY_IDS:
                raise UserError(f"{ann_path}: annotation id {ann['id']} has category_id {ann['category_id']}; "
                                f"valid: {', '.join(f'{c}={CATEGORY_NAMES[c]}' for c in sorted(CATEGORY_NAMES))}")
            anns_by_image[ann["image_id"]].append(ann)

        if len(images) < min_images:
            raise UserError(f"empty dataset: {ann_path} lists {len(images)} image(s), at least {min_images} needed")

        self._ids = sorted(images)
        self._images = images
        self._anns = anns_by_image
        self._metadata = self._load_metadata()

    def _check_status(self) -> dict | None:
        p = self.root / STATUS
        if not p.exists():
            return None  # a plain COCO dir from another tool: nothing says it is partial
        status = _read_json(p)
        if not status.get("complete", False):
            journal = self.root / JOURNAL
            n = journal_images(journal) if journal.exists() else status.get("images", 0)
            exp = status.get("expected_images")
            raise UserError(f"dataset {self.root} is partial ({STATUS} says complete=false): {n} image(s) written"
                            f"{f' of {exp}' if exp is not None else ''}; it can be resumed "
                            f"(CocoWriter(..., resume=True) / the collector's --resume) before it is read")
        return status

    def _load_metadata(self) -> list[dict]:
        p = self.root / METADATA
        by_id: dict[int, dict] = {}
        if p.exists():
            meta = _read_json(p, list, " (one object per image)")
            for m in meta:
                if isinstance(m, dict) and "image_id" in m:
                    by_id[m["image_id"]] = m
        # Aligned with dataset indices; images with no metadata get the minimal record.
        return [by_id.get(i, {"image_id": i, "file_name": self._images[i]["file_name"]}) for i in self._ids]

    # -- info

    def __len__(self) -> int:
        return len(self._ids)

    @property
    def image_ids(self) -> list[int]:
        """Image id of each index."""
        return list(self._ids)

    @property
    def metadata(self) -> list[dict]:
        """Per-index metadata dicts (image_id, file_name, scene, pose, seed, ...)."""
        return self._metadata

    @property
    def info(self) -> dict:
        return self._data.get("info") or {}

    @property
    def coco(self):
        """A ``pycocotools.coco.COCO`` of annotations.json (built once, its prints suppressed)."""
        if self._coco is None:
            from pycocotools.coco import COCO
            with contextlib.redirect_stdout(io.StringIO()):
                self._coco = COCO(str(self.root / ANNOTATIONS))
        return self._coco

    def image_sizes(self) -> list[tuple[int, int]]:
        """``(height, width)`` in pixels of each index."""
        return [(int(self._images[i]["height"]), int(self._images[i]["width"])) for i in self._ids]

    def category_counts(self) -> dict[str, int]:
        """Annotations per category name, all categories present (zeros included), by category id."""
        counts = {CATEGORY_NAMES[c]: 0 for c in sorted(CATEGORY_NAMES)}
        for anns in self._anns.values():
            for a in anns:
                counts[CATEGORY_NAMES[a["category_id"]]] += 1
        return counts

    def annotations(self, index: int) -> list[dict]:
        """Raw COCO annotation dicts of an index."""
        return self._anns[self._ids[index]]

    def _where(self, img: dict, ann: dict) -> str:
        return f"image {self.root / img['file_name']} (image id {img['id']}), annotation id {ann['id']}"

    def check_boxes(self) -> None:
        """Raise a one-line UserError at the first annotation whose box is wrong on its own
        (:func:`box_problem`: cheap, no image read); ``alp check`` lists every problem. The
        checks that need the mask run as each image is read (``__getitem__``)."""
        for i in self._ids:
            img = self._images[i]
            for ann in self._anns[i]:
                why = box_problem(ann, int(img["height"]), int(img["width"]))
                if why:
                    raise UserError(f"{self._where(img, ann)}: {why}; `alp check {self.root}` lists every problem")

    def subset(self, indices: Iterable[int]) -> torch.utils.data.Subset:
        return torch.utils.data.Subset(self, list(indices))

    collate_fn = staticmethod(collate_fn)

    # -- items

    def _open_png(self, path: Path, expect_hw: tuple[int, int]) -> Image.Image:
        try:
            img = Image.open(path)
            img.load()  # decode now, inside the try: PIL otherwise defers errors to first pixel access
        except FileNotFoundError:
            raise UserError(f"image file {path} is missing") from None
        except PermissionError:  # not "corrupt": the file may be whole
            raise UserError(f"image file {path} cannot be read: permission denied") from None
        except (OSError, UnidentifiedImageError, SyntaxError, ValueError) as e:
            raise UserError(f"image file {path} is corrupt or not a PNG: {one_line(e)}") from None
        if (img.height, img.width) != expect_hw:
            raise UserError(f"image file {path} is {img.width}x{img.height} but annotations say "
                            f"{expect_hw[1]}x{expect_hw[0]}")
        return img

    def load_rgb(self, index: int) -> np.ndarray:
        """uint8 [H, W, 3] of an index."""
        img = self._images[self._ids[index]]
        pil = self._open_png(self.root / img["file_name"], (int(img["height"]), int(img["width"])))
        return np.array(pil.convert("RGB"), dtype=np.uint8)  # a writable copy: torch.from_numpy warns otherwise

    def load_depth_m(self, index: int) -> np.ndarray:
        """float32 [H, W] depth in metres (0 = invalid) of an index."""
        img = self._images[self._ids[index]]
        path = self.root / img["depth_file"]
        pil = self._open_png(path, (int(img["height"]), int(img["width"])))
        arr = np.array(pil)
        if arr.ndim != 2:
            raise UserError(f"depth file {path} must be single-channel 16-bit, got mode {pil.mode}")
        return mm_to_depth(arr)

    def __getitem__(self, index: int) -> tuple[torch.Tensor, dict]:
        if index < 0:
            index += len(self)
        if not 0 <= index < len(self):
            raise IndexError(f"index {index} out of range for dataset of {len(self)} images")
        img = self._images[self._ids[index]]
        h, w = int(img["height"]), int(img["width"])
        rgb = self.load_rgb(index)
        anns = self._anns[img["id"]]
        k = len(anns)
        masks = np.zeros((k, h, w), dtype=np.uint8)
        boxes = np.zeros((k, 4), dtype=np.float32)
        for j, a in enumerate(anns):
            try:
                m = decode_segmentation(a["segmentation"], h, w)
            except Exception as e:  # pycocotools raises bare exceptions on bad RLE strings
                raise UserError(f"{self.root / ANNOTATIONS}: annotation id {a['id']} has a bad segmentation: "
                                f"{one_line(e)}") from None
            if m.shape != (h, w):
                raise UserError(f"{self.root / ANNOTATIONS}: annotation id {a['id']} mask is {list(m.shape)}, "
                                f"image is {[h, w]}")
            why = box_problem(a, h, w) or next(iter(mask_problems(a, m)), None)  # `alp check`'s checks
            if why:
                raise UserError(f"{self._where(img, a)}: {why}; `alp check {self.root}` lists every problem")
            masks[j] = m
            x, y, bw, bh = (float(v) for v in a["bbox"])
            boxes[j] = (x, y, x + bw, y + bh)
        target = {
            "boxes": torch.from_numpy(boxes),
            "labels": torch.tensor([a["category_id"] for a in anns], dtype=torch.int64),
            "masks": torch.from_numpy(masks),
            "image_id": int(img["id"]),
            "area": torch.tensor([float(a.get("area", masks[j].sum())) for j, a in enumerate(anns)],
                                 dtype=torch.float32),
            "iscrowd": torch.tensor([int(a.get("iscrowd", 0)) for a in anns], dtype=torch.int64),
            "object_ids": torch.tensor([int(a.get("object_id", -1)) for a in anns], dtype=torch.int64),
        }
        if self.load_depth:
            target["depth"] = torch.from_numpy(self.load_depth_m(index))
        image = torch.from_numpy(rgb).permute(2, 0, 1).float().div_(255.0).contiguous()
        if self.transforms is not None:
            image, target = self.transforms(image, target)
        return image, target

    def __repr__(self) -> str:
        return f"CocoDataset({str(self.root)!r}, images={len(self)}, annotations={sum(map(len, self._anns.values()))})"


def load_dataset(root: str | os.PathLike, **kwargs) -> CocoDataset:
    """``CocoDataset(root, **kwargs)``: validate and open a dataset dir."""
    return CocoDataset(root, **kwargs)
