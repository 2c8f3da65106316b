"""A chunked on-disk store of every rollout frame with its action and episode id.

Frames go to ``DIR/chunk_NNNNNN.npz`` (``rgb`` uint8 [M, H, W, 3], ``action`` int8 [M]
(the action taken from the frame, -1 if none yet), ``env`` int16, ``episode_id`` int64,
``step`` int32), each written atomically once ``chunk_size`` frames are buffered. A
resumed run passes the number of chunks its checkpoint knew about; later chunks (written
after that checkpoint) are removed so the store matches the run exactly.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Iterator

import numpy as np

from alp.fileio import atomic_open

KEYS = ("rgb", "action", "env", "episode_id", "step")


class FrameStore:
    def __init__(self, out_dir: str | os.PathLike, chunk_size: int = 1024, resume_chunks: int | None = None):
        self.dir = Path(out_dir)
        self.dir.mkdir(parents=True, exist_ok=True)
        self.chunk_size = int(chunk_size)
        existing = sorted(self.dir.glob("chunk_*.npz"))
        if resume_chunks is None and existing:
            from alp.errors import UserError
            raise UserError(f"frame store {self.dir} is not empty; resume the run or pick another dir")
        keep = resume_chunks or 0
        for p in existing[keep:]:
            p.unlink()
        self.num_chunks = keep
        self._buf: dict[str, list] = {k: [] for k in KEYS}

    def add(self, rgb: np.ndarray, action: np.ndarray, env: np.ndarray, episode_id: np.ndarray,
            step: np.ndarray) -> None:
        """Add a batch of frames: rgb ``[B, H, W, 3]``, the rest ``[B]``."""
        for k, v in zip(KEYS, (rgb, action, env, episode_id, step)):
            self._buf[k].extend(np.asarray(v))
        while len(self._buf["rgb"]) >= self.chunk_size:
            self._flush(self.chunk_size)

    def _flush(self, n: int) -> None:
        arrays = {k: np.stack(self._buf[k][:n]) for k in KEYS}
        for k in KEYS:
            del self._buf[k][:n]
        arrays["action"] = arrays["action"].astype(np.int8)
        arrays["env"] = arrays["env"].astype(np.int16)
        arrays["episode_id"] = arrays["episode_id"].astype(np.int64)
        arrays["step"] = arrays["step"].astype(np.int32)
        path = self.dir / f"chunk_{self.num_chunks:06d}.npz"
        with atomic_open(path, "wb") as f:  # a file object: savez appends no ".npz" to the temp name
            np.savez(f, **arrays)
        self.num_chunks += 1

    def pending(self) -> int:
        return len(self._buf["rgb"])

    def flush(self) -> int:
        """Write the buffered frames as a (possibly short) chunk; return the chunk count."""
        if self._buf["rgb"]:
            self._flush(len(self._buf["rgb"]))
        return self.num_chunks

    close = flush


def read_frames(store_dir: str | os.PathLike) -> Iterator[dict[str, np.ndarray]]:
    """Yield the chunks in order as dicts of arrays."""
    for p in sorted(Path(store_dir).glob("chunk_*.npz")):
        with np.load(p) as z:
            yield {k: z[k] for k in KEYS}
