"""The writer of a dataset directory: :class:`CocoWriter`, image by image, crash-safely and resumably.

The files it writes are those of :mod:`alp.data.coco.format`; while it writes, the truth is
the journal (:mod:`alp.data.coco.journal`).
"""
from __future__ import annotations

import io
import json
import os
from pathlib import Path
from typing import Any, Sequence

import numpy as np
from PIL import Image

from alp.data.coco.format import (ANNOTATIONS, DEPTH_DIR, FORMAT, METADATA, RGB_DIR, STATUS, VALID_CATEGORY_IDS,
                                  depth_to_mm, dumps, encode_mask, json_default, mask_bbox, one_line)
from alp.data.coco.journal import JOURNAL, Journal, read_journal
from alp.errors import UserError
from alp.fileio import atomic_write_bytes
from alp.protocol import COCO_CATEGORIES


def _atomic_write_json(path: Path, obj: Any, *, indent: int | None = None, fsync: bool = True) -> None:
    text = json.dumps(obj, default=json_default, indent=indent,
                      separators=(",", ":") if indent is None else None, allow_nan=False)
    atomic_write_bytes(path, (text + "\n").encode("utf-8"), fsync=fsync)


def _atomic_write_png(path: Path, array: np.ndarray) -> None:
    """Save a uint8 [H,W,3] or uint16 [H,W] array as PNG, atomically and durably.

    The PNG is fsynced before the journal line that refers to it is written, so a
    journal line never outlives its image after a crash.
    """
    buf = io.BytesIO()
    Image.fromarray(array).save(buf, format="PNG", compress_level=1)  # speed over size: collectors are hot loops
    atomic_write_bytes(path, buf.getvalue(), fsync=True)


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
        self._journal = Journal(self.out_dir / JOURNAL)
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
            stored_header, records = read_journal(d / JOURNAL)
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
        self.info: dict = json.loads(dumps(dict(info or {})))
        self.expected_images = None if expected_images is None else int(expected_images)

        (d / RGB_DIR).mkdir(parents=True, exist_ok=True)
        (d / DEPTH_DIR).mkdir(parents=True, exist_ok=True)
        # Rewritten whole (atomically) rather than appended to: this drops a torn last line and records the header.
        self._journal.rewrite(self.info, self.expected_images, self._records)
        self._write_status(complete=False)

    # -- resume helpers

    def _read_status_for_resume(self) -> dict:
        p = self.out_dir / STATUS
        if not p.exists():
            raise UserError(f"cannot resume {self.out_dir}: it has no {STATUS}, so it is not an alp dataset dir; "
                            f"pick another output dir")
        try:
            status = json.loads(p.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise UserError(f"cannot resume: {p} is not valid JSON ({one_line(e)})") from None
        if not isinstance(status, dict):
            raise UserError(f"cannot resume: {p} must hold a JSON object")
        return status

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
        line = dumps({"kind": "image", "image": image, "annotations": anns, "meta": meta_rec})
        self._journal.append(line)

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
        self._journal.rewrite(self.info, self.expected_images, self._records)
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
        self._journal.close()
        (self.out_dir / JOURNAL).unlink(missing_ok=True)
        self._closed = True
        return self.out_dir

    def abandon(self) -> None:
        """Close the journal file without finishing: the dir stays partial and resumable."""
        self._journal.close()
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
        journal = getattr(self, "_journal", None)
        if journal is not None:
            journal.close()
