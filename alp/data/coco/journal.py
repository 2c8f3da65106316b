"""The journal: ``journal.jsonl``, the truth about a dataset while :class:`~alp.data.coco.writer.CocoWriter` writes it.

Its first line is a header ``{"kind": "header", "format", "info", "expected_images"}``; then one
line ``{"kind": "image", "image", "annotations", "meta"}`` per image, in image-id order, each
fsynced after the image's PNGs. A kill can tear only the last line; :func:`read_journal` drops
it. The journal is removed when the dataset is complete (``status.json`` says so first).
"""
from __future__ import annotations

import json
import os
from pathlib import Path

from alp.data.coco.format import FORMAT, dumps
from alp.errors import UserError
from alp.fileio import atomic_write_bytes

JOURNAL = "journal.jsonl"


def read_journal(path: str | os.PathLike, *, strict: bool = True) -> tuple[dict | None, list[dict]]:
    """``(header or None, image records)`` of a journal; ``(None, [])`` if there is none.

    A torn last line (unterminated, or unparsable and last) is dropped. ``strict`` (the writer's
    rule, before it resumes): an unparsable line before the last, an image id out of order or an
    unknown record kind is a one-line UserError. Not strict (a reader saying how far a partial
    dataset got): such lines are skipped. OSError (an unreadable file) passes through.
    """
    p = Path(path)
    if not p.exists():
        return None, []
    # Everything after the last newline is an unterminated line: a write torn by the crash.
    complete_lines = p.read_bytes().split(b"\n")[:-1]
    header, records = None, []
    for n, line in enumerate(complete_lines, 1):
        if not line.strip():
            continue
        try:
            rec = json.loads(line.decode("utf-8"))
        except (json.JSONDecodeError, UnicodeDecodeError):
            if n == len(complete_lines) or not strict:
                continue  # a torn last line that happens to end in a newline
            raise UserError(f"journal {p} is corrupt at line {n} (not the last line, so not a torn write); "
                            f"the dataset cannot be resumed, pick another output dir") from None
        kind = rec.get("kind") if isinstance(rec, dict) else None
        if kind == "header":
            header = rec
        elif kind == "image":
            if strict and rec["image"]["id"] != len(records):
                raise UserError(f"journal {p} line {n}: image id {rec['image']['id']} out of order "
                                f"(expected {len(records)}); the dataset cannot be resumed")
            records.append(rec)
        elif strict:
            raise UserError(f"journal {p} line {n}: unknown record kind {kind!r}")
    return header, records


def journal_images(path: str | os.PathLike) -> int:
    """Images a journal records (its parsable image lines); 0 if it cannot be read."""
    try:
        return len(read_journal(path, strict=False)[1])
    except OSError:
        return 0


def stored_info(out_dir: str | os.PathLike) -> dict | None:
    """The ``info`` a partial dataset was started with (its journal header); None if there is none."""
    header, _ = read_journal(Path(out_dir) / JOURNAL, strict=False)
    return header.get("info") if header is not None else None


class Journal:
    """The open journal of a dataset being written (``path``): :meth:`rewrite` replaces it whole,
    atomically (a header, then ``records``), and :meth:`append` adds one line, fsynced."""

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        self._f = None

    def rewrite(self, info: dict, expected_images: int | None, records: list[dict]) -> None:
        """Write the header and ``records`` as the whole journal (atomically, fsynced), then
        reopen it for appending. Rewriting rather than appending also drops a torn last line,
        which later appends would otherwise glue onto."""
        self.close()
        header = {"kind": "header", "format": FORMAT, "info": info, "expected_images": expected_images}
        lines = [dumps(header)] + [dumps(rec) for rec in records]
        atomic_write_bytes(self.path, ("\n".join(lines) + "\n").encode("utf-8"), fsync=True)
        self._f = open(self.path, "a", encoding="utf-8")

    def append(self, line: str) -> None:
        """Add one record line (no newline in it) and fsync it; a full disk names the file."""
        try:
            self._f.write(line + "\n")
            self._f.flush()
            os.fsync(self._f.fileno())
        except OSError as e:  # a full disk: name the file (a torn line is dropped on resume)
            if e.filename is None:
                e.filename = str(self.path)
            raise

    @property
    def closed(self) -> bool:
        return self._f is None or self._f.closed

    def close(self) -> None:
        if not self.closed:
            self._f.close()
