"""The frames an exploration run recorded (``record_frames.enabled=true``), for contrastive learning.

Loads a run's frame store (``alp/data/frame_store.py``) into memory with its index, splits
it by episode into a training and a held-out part, and samples the two kinds of batch the
contrastive baselines need: single frames (SimCLR) and (frame, frame up to ``max_offset``
steps later in the same episode) pairs (CPC). An episode is an (env, episode_id) pair.

Memory: every kept frame is held as uint8 (160x120 RGB: 57.6 kB, so 100k frames are
5.8 GB). ``max_frames`` keeps evenly spaced chunks up to that many frames; a chunk holds
consecutive steps of every env, so the within-episode pairs survive inside it.
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from alp.errors import UserError


def frames_dir(path: str | os.PathLike | None) -> Path:
    """A run dir (with ``frames/``) or a frame-store dir -> the frame-store dir."""
    if not path:
        raise UserError("data.frames is not set; valid: the run dir of `alp pretrain ... "
                        "record_frames.enabled=true` (or its frames/ dir)")
    p = Path(path)
    if (p / "frames").is_dir():
        p = p / "frames"
    if not p.is_dir() or not any(p.glob("chunk_*.npz")):
        raise UserError(f"data.frames={path}: no recorded frames (chunk_*.npz) there; valid: the run dir of "
                        f"`alp pretrain ... record_frames.enabled=true` or its frames/ dir")
    return p


class RecordedFrames:
    """In-memory recorded frames with episode bookkeeping.

    Attributes: ``rgb`` uint8 [M, H, W, 3]; ``env``, ``episode`` (a dense episode index),
    ``step`` int64 [M]; ``train`` / ``heldout``: frame indices of the two splits.
    """

    def __init__(self, path, holdout: float = 0.1, max_frames: int = 0, seed: int = 0):
        if not 0.0 < float(holdout) < 1.0:
            raise UserError(f"data.holdout={holdout}; valid: a share of episodes strictly between 0 and 1")
        d = frames_dir(path)
        chunks = sorted(d.glob("chunk_*.npz"))
        sizes = []
        for p in chunks:
            with np.load(p) as z:
                sizes.append(len(z["env"]))  # reads only the small array
        keep = np.arange(len(chunks))
        if max_frames and sum(sizes) > max_frames:
            per = max(1, int(round(max_frames / np.mean(sizes))))
            keep = np.unique(np.linspace(0, len(chunks) - 1, per).round().astype(int))
        rgb, env, epi, step = [], [], [], []
        for i in keep:
            with np.load(chunks[i]) as z:
                rgb.append(z["rgb"])
                env.append(z["env"].astype(np.int64))
                epi.append(z["episode_id"].astype(np.int64))
                step.append(z["step"].astype(np.int64))
        self.dir = d
        self.rgb = np.concatenate(rgb)
        self.env = np.concatenate(env)
        self.step = np.concatenate(step)
        keys = np.stack([self.env, np.concatenate(epi)], 1)
        _, self.episode = np.unique(keys, axis=0, return_inverse=True)
        self.episode = self.episode.reshape(-1)
        n_ep = int(self.episode.max()) + 1
        if n_ep < 2:
            raise UserError(f"data.frames={path} holds one episode; the held-out split needs at least 2 "
                            f"(record a longer run or shorter episodes, env.max_steps)")
        # Hold out a share of every env's episodes (at least one where it has two), so both
        # splits see every env: CPC's negatives come from the other envs.
        ep_env = np.zeros(n_ep, np.int64)
        ep_env[self.episode] = self.env
        rng = np.random.default_rng(seed)
        held = np.zeros(n_ep, bool)
        for e in np.unique(ep_env):
            mine = np.flatnonzero(ep_env == e)
            if len(mine) >= 2:
                held[rng.choice(mine, max(1, int(round(holdout * len(mine)))), replace=False)] = True
        if not held.any():  # every env ran a single episode: hold out whole episodes
            held[rng.choice(n_ep, max(1, int(round(holdout * n_ep))), replace=False)] = True
        self.held_episodes = held
        self.train = np.flatnonzero(~held[self.episode])
        self.heldout = np.flatnonzero(held[self.episode])
        self._next: dict[int, np.ndarray] = {}

    def __len__(self) -> int:
        return len(self.rgb)

    @property
    def num_episodes(self) -> int:
        return len(self.held_episodes)

    def split(self, name: str) -> np.ndarray:
        if name not in ("train", "heldout"):
            raise ValueError(f"split {name!r}; valid: train, heldout")
        return self.train if name == "train" else self.heldout

    def successors(self, max_offset: int) -> np.ndarray:
        """``[M, max_offset]`` index of the frame k = 1..max_offset steps later in the same
        episode, or -1 where there is none (episode end, or a chunk not kept)."""
        if max_offset not in self._next:
            order = np.lexsort((self.step, self.episode))  # by episode, then step
            ep, st = self.episode[order], self.step[order]
            out = np.full((len(self), max_offset), -1, np.int64)
            for k in range(1, max_offset + 1):
                # frame order[j + m] is k steps after order[j] when same episode and step + k;
                # steps inside an episode are unique and increasing, so m <= k suffices
                for m in range(1, k + 1):
                    a, b = order[:-m], order[m:]
                    ok = (ep[:-m] == ep[m:]) & (st[m:] - st[:-m] == k)
                    out[a[ok], k - 1] = b[ok]
            self._next[max_offset] = out
        return self._next[max_offset]
