"""Checkpoints of a Stage 1 run: what they hold, how a resume restores it.

A checkpoint, written at a rollout boundary, holds the networks, the optimisers, the
RNG states, the collector's counts, the episode bookkeeping, row 0 of the rollout
storage, and the actions every env took so far. The simulator is deterministic, so on
resume the freshly reset envs are stepped through those actions again (the *replay*),
which brings them back to the state they had; the run then continues exactly as an
uninterrupted one would. With ``ppo.overlap`` a checkpoint also holds the rollout that was
acted but not yet learned from, whole (``alp.rl.overlap``).

Each part gives its own state (``state_dict``) and takes it back (``load_state_dict``);
``Pretrainer.state_dict`` / ``load_state_dict`` assemble them. This module holds what they
share: where the file goes, how it is written and read, and the RNG states.
"""
from __future__ import annotations

import random
import time
from pathlib import Path

import numpy as np
import torch

from alp.errors import UserError
from alp.fileio import atomic_torch_save

CHECKPOINT = "checkpoint.pt"


def atomic_save(obj, path: Path) -> None:
    """``torch.save`` to a temporary file, then rename: a crash leaves the old file or the new one."""
    atomic_torch_save(obj, path, mkdir=False)


def checkpoint_path(run_dir: Path, rank: int) -> Path:
    """Rank 0 writes ``checkpoint.pt``; other DD-PPO ranks keep their own env state beside it."""
    return Path(run_dir) / (CHECKPOINT if rank == 0 else f"checkpoint.rank{rank}.pt")


def first_line(e: BaseException) -> str:
    lines = str(e).strip().splitlines()
    return lines[0] if lines else type(e).__name__


def read_checkpoint(path: Path, device) -> dict:
    """Load a checkpoint for a resume; a torn or foreign file is a one-line UserError."""
    try:
        return torch.load(path, map_location=device, weights_only=False)
    except Exception as e:  # torch raises several kinds for a torn or foreign file
        raise UserError(f"--resume: {path} is not a readable checkpoint ({first_line(e)})") from None


def rng_state(np_rng: np.random.Generator) -> dict:
    return {"torch": torch.get_rng_state(), "numpy_gen": np_rng.bit_generator.state,
            "numpy_global": np.random.get_state(), "python": random.getstate()}


def set_rng_state(d: dict, np_rng: np.random.Generator) -> None:
    torch.set_rng_state(d["torch"])
    np_rng.bit_generator.state = d["numpy_gen"]
    np.random.set_state(d["numpy_global"])
    random.setstate(d["python"])
