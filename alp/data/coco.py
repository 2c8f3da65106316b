"""The project's dataset format: COCO instances JSON with RLE masks, plus depth.

A dataset directory looks like this::

    rgb/000000.png          RGB uint8 PNG, [H, W, 3]
    depth/000000.png        16-bit grayscale PNG, depth in millimetres (uint16, 0 = invalid)
    annotations.json        COCO instances (images, annotations, categories, info)
    metadata.json           one dict per image: image_id, file_name, scene, pose, seed, ...
    status.json             {"complete": bool, "images": n, "expected_images": N|null, "format": "alp-coco-1"}
    journal.jsonl           only while the dataset is being written (see CocoWriter)

Every collector writes through :class:`CocoWriter`; training and evaluation read
through :class:`CocoDataset`, which validates the directory up front so that a bad
file is reported once, by name, instead of failing deep inside a training loop.
"""
from __future__ import annotations

import contextlib
import io
import json
import os
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

import numpy as np
import torch
from PIL import Image, UnidentifiedImageError
from pycocotools import mask as mask_util

from alp.data.transforms import collate as collate_fn
from alp.fileio import atomic_write_bytes
from alp.protocol import CATEGORY_NAMES, COCO_CATEGORIES
from alp.errors import UserError

FORMAT = "alp-coco-1"
ANNOTATIONS = "annotations.json"
METADATA = "metadata.json"
STATUS = "status.json"
JOURNAL = "journal.jsonl"
RGB_DIR = "rgb"
DEPTH_DIR = "depth"
# Depth is stored as integer millimetres in uint16, so 65.535 m is the farthest depth kept.
DEPTH_SCALE = 1000.0
DEPTH_MAX_MM = 65535
VALID_CATEGORY_IDS = frozenset(CATEGORY_NAMES)

__all__ = [
    "CocoWriter", "CocoDataset", "load_dataset", "collate_fn", "encode_mask", "decode_segmentation",
    "mask_bbox", "box_problem", "mask_problems", "depth_to_mm", "mm_to_depth", "FORMAT",
]


# ----------------------------------------------------------------------------- helpers

def _json_default(obj: Any) -> Any:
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


def _dumps(obj: Any) -> str:
    return json.dumps(obj, default=_json_default, separators=(",", ":"), allow_nan=False)


def _atomic_write_bytes(path: Path, data: bytes, *, fsync: bool = True) -> None:
    """Write ``data`` atomically and, by default, durably: a dataset's files are fsynced
    before the journal line that refers to them (see :meth:`CocoWriter.add`)."""
    atomic_write_bytes(path, data, fsync=fsync)


def _atomic_write_json(path: Path, obj: Any, *, indent: int | None = None, fsync: bool = True) -> None:
    text = json.dumps(obj, default=_json_default, indent=indent,
                      separators=(",", ":") if indent is None else None, allow_nan=False)
    _atomic_write_bytes(path, (text + "\n").encode("utf-8"), fsync=fsync)


def _atomic_write_png(path: Path, array: np.ndarray) -> None:
    """Save a uint8 [H,W,3] or uint16 [H,W] array as PNG, atomically and durably.

    The PNG is fsynced before the journal line that refers to it is written, so a
    journal line never outlives its image after a crash.
    """
    buf = io.BytesIO()
    Image.fromarray(array).save(buf, format="PNG", compress_level=1)  # speed over size: collectors are hot loops
    _atomic_write_bytes(path, buf.getvalue())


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


def _one_line(e: BaseException) -> str:
    s = str(e).strip().splitlines()
    return s[0] if s else type(e).__name__


# ----------------------------------------------------------------------------- writer

def stored_info(out_dir: str | os.PathLike) -> dict | None:
    """The ``info`` a partial dataset was started with (its journal header); None if there is none."""
    p = Path(out_dir) / JOURNAL
    if not p.is_file():
        return None
    first = p.read_bytes().split(b"\n", 1)[0]
    try:
        header = json.loads(first.decode("utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError):
        return None
    return header.get("info") if isinstance(header, dict) and header.get("kind") == "header" else None


class CocoWriter:
    """Write a dataset directory image by image, crash-safely and resumably.

    ``CocoWriter(out_dir, *, info=None, expected_images=None, resume=False)``

    * The directory is created at once with ``status.json`` saying ``complete: false``.
    * :meth:`add` writes the two PNGs (temp file + ``os.replace``), then appends one
      JSON line (image record + its annotations + meta) to ``journal.jsonl`` and
      fsyncs it. Only journal lines count: a PNG without its line is overwritten later.
    * :meth:`close` (or leaving a ``with`` block without an exception) writes
      ``annotations.json`` and ``metadata.json`` atomically, then marks the status
      complete and removes the journal.
    * After an interruption, ``CocoWriter(out_dir, resume=True)`` reads the journal
      (a torn last line is dropped), and continues with the next image id. The result
      is byte-identical to an uninterrupted run given the same inputs.

    Image ids are 0..n-1 in the order added; annotation ids are 1.. in the same order.
    ``info`` and ``expected_images`` default, on resume, to the values of the first run.
    """

    def __init__(self, out_dir: str | os.PathLike, *, info: dict | None = None,
                 expected_images: int | None = None, resume: bool = False):
        self.out_dir = Path(out_dir)
        self._closed = False
        self._journal_f = None
        # One {"image", "annotations", "meta"} record per image, exactly as in the journal.
        self._records: list[dict] = []
        self._next_ann_id = 1
        stored_header: dict | None = None

        d = self.out_dir
        if d.exists() and not d.is_dir():
            raise UserError(f"dataset path {d} exists and is not a directory; pick another output dir")
        nonempty = d.is_dir() and any(d.iterdir())
        if nonempty and not resume:
            raise UserError(f"output dir {d} already exists and is not empty; pass resume=True (--resume) "
                            f"to continue it, or pick another dir")
        if nonempty:
            status = self._read_status_for_resume()
            if status.get("complete"):
                raise UserError(f"dataset {d} is already complete ({status.get('images')} images); "
                                f"nothing to resume, pick another output dir")
            stored_header, records = self._read_journal()
            for rec in records:
                self._append_record(rec)
            self._remove_stale_tmp()

        if info is None and stored_header is not None:
            info = stored_header.get("info")
        if expected_images is None and stored_header is not None:
            expected_images = stored_header.get("expected_images")
        if expected_images is not None and int(expected_images) < 0:
            raise UserError(f"expected_images must be >= 0, got {expected_images}")
        # Round-trip through JSON so in-memory values equal what a resumed run reads back.
        self.info: dict = json.loads(_dumps(dict(info or {})))
        self.expected_images = None if expected_images is None else int(expected_images)

        (d / RGB_DIR).mkdir(parents=True, exist_ok=True)
        (d / DEPTH_DIR).mkdir(parents=True, exist_ok=True)
        # Rewrite the journal whole (atomically) rather than appending: this both drops a
        # torn last line, which later appends would otherwise glue onto, and records the header.
        header = {"kind": "header", "format": FORMAT, "info": self.info, "expected_images": self.expected_images}
        lines = [_dumps(header)]
        lines.extend(_dumps(rec) for rec in self._records)
        _atomic_write_bytes(d / JOURNAL, ("\n".join(lines) + "\n").encode("utf-8"))
        self._write_status(complete=False)
        self._journal_f = open(d / JOURNAL, "a", encoding="utf-8")

    # -- resume helpers

    def _read_status_for_resume(self) -> dict:
        p = self.out_dir / STATUS
        if not p.exists():
            raise UserError(f"cannot resume {self.out_dir}: it has no {STATUS}, so it is not an alp dataset dir; "
                            f"pick another output dir")
        try:
            status = json.loads(p.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise UserError(f"cannot resume: {p} is not valid JSON ({_one_line(e)})") from None
        if not isinstance(status, dict):
            raise UserError(f"cannot resume: {p} must hold a JSON object")
        return status

    def _read_journal(self) -> tuple[dict | None, list[dict]]:
        """Header and image records of the journal; a torn (unterminated or unparsable) last line is dropped."""
        p = self.out_dir / JOURNAL
        if not p.exists():
            return None, []
        raw = p.read_bytes()
        parts = raw.split(b"\n")
        # Everything after the last newline is an unterminated line: a write torn by the crash.
        complete_lines, _torn = parts[:-1], parts[-1]
        header, records = None, []
        for n, line in enumerate(complete_lines, 1):
            if not line.strip():
                continue
            try:
                rec = json.loads(line.decode("utf-8"))
            except (json.JSONDecodeError, UnicodeDecodeError):
                if n == len(complete_lines):
                    break  # a torn last line that happens to end in a newline
                raise UserError(f"journal {p} is corrupt at line {n} (not the last line, so not a torn write); "
                                f"the dataset cannot be resumed, pick another output dir") from None
            kind = rec.get("kind") if isinstance(rec, dict) else None
            if kind == "header":
                header = rec
            elif kind == "image":
                if rec["image"]["id"] != len(records):
                    raise UserError(f"journal {p} line {n}: image id {rec['image']['id']} out of order "
                                    f"(expected {len(records)}); the dataset cannot be resumed")
                records.append(rec)
            else:
                raise UserError(f"journal {p} line {n}: unknown record kind {kind!r}")
        return header, records

    def _remove_stale_tmp(self) -> None:
        for sub in (RGB_DIR, DEPTH_DIR, "."):
            folder = self.out_dir / sub
            if folder.is_dir():
                for f in folder.glob("*.tmp"):
                    f.unlink(missing_ok=True)

    # -- public API

    @property
    def num_written(self) -> int:
        """How many images the dataset holds (journal lines so far, including earlier runs)."""
        return len(self._records)

    @property
    def remaining(self) -> int | None:
        """``expected_images - num_written`` (>= 0), or None if no target was given."""
        if self.expected_images is None:
            return None
        return max(0, self.expected_images - self.num_written)

    @property
    def next_image_id(self) -> int:
        return len(self._records)

    def _append_record(self, rec: dict) -> None:
        self._records.append(rec)
        if rec["annotations"]:
            self._next_ann_id = rec["annotations"][-1]["id"] + 1

    def _write_status(self, complete: bool) -> None:
        # No fsync here: status is advisory while writing (the journal is the truth);
        # the final complete=true write is fsynced in close().
        _atomic_write_json(self.out_dir / STATUS, {"complete": complete, "images": self.num_written,
                                                   "expected_images": self.expected_images, "format": FORMAT},
                           fsync=complete)

    def add(self, rgb: np.ndarray, depth_m: np.ndarray, instances: np.ndarray, objects: Sequence[dict],
            meta: dict | None = None) -> int:
        """Add one frame; return its image id.

        Args:
            rgb: uint8 [H, W, 3].
            depth_m: float [H, W], metres; 0 or non-finite = invalid; kept to the mm, up to 65.535 m.
            instances: integer [H, W]; 0 = background, value ``v > 0`` is object id ``v - 1``.
            objects: dicts ``{"object_id": int, "category_id": 1..8, "bbox": [x, y, w, h]}``.
                The object's mask is ``instances == object_id + 1``; area and bbox are
                computed from that mask (the given bbox is ignored). Objects whose mask is
                empty (not visible) get no annotation.
            meta: per-image metadata, e.g. ``{"scene": str, "pose": [x, y, heading_deg], "seed": int}``;
                any further JSON-able keys are kept. Missing scene/pose/seed are stored as null.
        """
        if self._closed:
            raise ValueError(f"CocoWriter for {self.out_dir} is closed")
        rgb = np.asarray(rgb)
        depth_m = np.asarray(depth_m)
        instances = np.asarray(instances)
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise ValueError(f"rgb must be uint8 [H,W,3], got {rgb.dtype} {list(rgb.shape)}")
        h, w = rgb.shape[:2]
        if depth_m.shape != (h, w):
            raise ValueError(f"depth_m must be [H,W]={[h, w]}, got {list(depth_m.shape)}")
        if instances.shape != (h, w) or not np.issubdtype(instances.dtype, np.integer):
            raise ValueError(f"instances must be integer [H,W]={[h, w]}, got {instances.dtype} {list(instances.shape)}")

        image_id = self.next_image_id
        stem = f"{image_id:06d}.png"
        rgb_rel, depth_rel = f"{RGB_DIR}/{stem}", f"{DEPTH_DIR}/{stem}"
        _atomic_write_png(self.out_dir / rgb_rel, np.ascontiguousarray(rgb))
        _atomic_write_png(self.out_dir / depth_rel, depth_to_mm(depth_m))

        next_ann_id = self._next_ann_id
        anns: list[dict] = []
        seen: set[int] = set()
        for obj in objects:
            oid, cid = int(obj["object_id"]), int(obj["category_id"])
            if cid not in VALID_CATEGORY_IDS:
                raise ValueError(f"object {oid}: category_id {cid} not in {sorted(VALID_CATEGORY_IDS)}")
            if oid in seen:
                raise ValueError(f"object_id {oid} given twice for image {image_id}")
            seen.add(oid)
            mask = instances == (oid + 1)
            bbox = mask_bbox(mask)
            if bbox is None:
                continue  # listed by the simulator but fully occluded / off-screen
            anns.append({"id": next_ann_id + len(anns), "image_id": image_id, "category_id": cid,
                         "segmentation": encode_mask(mask), "area": int(mask.sum()), "bbox": bbox,
                         "iscrowd": 0, "object_id": oid})

        meta = dict(meta or {})
        for key in ("scene", "pose", "seed"):
            meta.setdefault(key, None)
        meta_rec = {"image_id": image_id, "file_name": rgb_rel, **{k: v for k, v in meta.items()
                                                                   if k not in ("image_id", "file_name")}}
        image = {"id": image_id, "file_name": rgb_rel, "width": w, "height": h, "depth_file": depth_rel}
        line = _dumps({"kind": "image", "image": image, "annotations": anns, "meta": meta_rec})
        try:
            self._journal_f.write(line + "\n")
            self._journal_f.flush()
            os.fsync(self._journal_f.fileno())
        except OSError as e:  # a full disk: name the file (a torn line is dropped on resume)
            if e.filename is None:
                e.filename = str(self.out_dir / JOURNAL)
            raise

        # Keep the JSON-parsed record, so a resumed run (which reads the journal) builds identical files.
        self._append_record(json.loads(line))
        self._write_status(complete=False)
        return image_id

    def truncate(self, n: int) -> int:
        """Forget the images after the first ``n`` (a collector resuming from a checkpoint
        written before them); returns how many were dropped. Their PNGs are overwritten
        by the next :meth:`add` calls; the journal is rewritten atomically."""
        if self._closed:
            raise ValueError(f"CocoWriter for {self.out_dir} is closed")
        n = int(n)
        if not 0 <= n <= self.num_written:
            raise ValueError(f"cannot truncate {self.num_written} images to {n}")
        dropped = self.num_written - n
        if dropped == 0:
            return 0
        kept = self._records[:n]
        self._records = []
        self._next_ann_id = 1
        for rec in kept:
            self._append_record(rec)
        header = {"kind": "header", "format": FORMAT, "info": self.info, "expected_images": self.expected_images}
        self._journal_f.close()
        lines = [_dumps(header)] + [_dumps(rec) for rec in self._records]
        _atomic_write_bytes(self.out_dir / JOURNAL, ("\n".join(lines) + "\n").encode("utf-8"))
        self._journal_f = open(self.out_dir / JOURNAL, "a", encoding="utf-8")
        self._write_status(complete=False)
        return dropped

    def close(self) -> Path:
        """Finish the dataset: annotations.json, metadata.json, status complete, journal removed.

        Idempotent. Returns the dataset dir.
        """
        if self._closed:
            return self.out_dir
        coco = {"info": self.info, "images": [r["image"] for r in self._records],
                "annotations": [a for r in self._records for a in r["annotations"]],
                "categories": COCO_CATEGORIES}
        _atomic_write_json(self.out_dir / ANNOTATIONS, coco)
        _atomic_write_json(self.out_dir / METADATA, [r["meta"] for r in self._records], indent=1)
        self._write_status(complete=True)
        # The journal goes last: if we crash before this, status already says complete and readers ignore it.
        self._journal_f.close()
        (self.out_dir / JOURNAL).unlink(missing_ok=True)
        self._closed = True
        return self.out_dir

    def abandon(self) -> None:
        """Close the journal file without finishing: the dir stays partial and resumable."""
        if self._journal_f is not None and not self._journal_f.closed:
            self._journal_f.close()
        self._closed = True

    def __enter__(self) -> "CocoWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            # Leave the dir partial so it can be resumed; the journal is already on disk.
            self.abandon()

    def __del__(self):  # pragma: no cover - best effort
        f = getattr(self, "_journal_f", None)
        if f is not None and not f.closed:
            f.close()


# ----------------------------------------------------------------------------- reader

def _read_json(path: Path, kind: type = dict, expected: str = ""):
    """A JSON object (or list, with ``kind=list``) from ``path``, or a one-line UserError naming the file."""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise UserError(f"{path} is not valid JSON: {_one_line(e)}") from None
    if not isinstance(data, kind):
        raise UserError(f"{path} must hold a JSON {'object' if kind is dict else 'list'}{expected}")
    return data


def _journal_count(path: Path) -> int:
    """Images recorded in a journal (complete, parsable image lines)."""
    try:
        raw = path.read_bytes()
    except OSError:
        return 0
    n = 0
    for line in raw.split(b"\n")[:-1]:
        try:
            rec = json.loads(line)
        except (json.JSONDecodeError, UnicodeDecodeError):
            continue
        if isinstance(rec, dict) and rec.get("kind") == "image":
            n += 1
    return n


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
            n = _journal_count(journal) if journal.exists() else status.get("images", 0)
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
            raise UserError(f"image file {path} is corrupt or not a PNG: {_one_line(e)}") from None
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
                                f"{_one_line(e)}") from None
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
