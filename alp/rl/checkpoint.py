"""Checkpoints of a Stage 1 run: what they hold, how a resume restores it.

A checkpoint, written at a rollout boundary, holds the networks, the optimisers, the
RNG states, the collector's counts, the episode bookkeeping, row 0 of the rollout
storage, and the actions every env took so far. The simulator is deterministic, so on
resume the freshly reset envs are stepped through those actions again (the *replay*),
which brings them back to the state they had; the run then continues exactly as an
uninterrupted one would. With ``ppo.overlap`` a checkpoint also holds the rollout that was
acted but not yet learned from, whole (``alp.rl.overlap``).
"""
from __future__ import annotations

import random
import time
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch

from alp.errors import UserError
from alp.fileio import atomic_torch_save

if TYPE_CHECKING:  # the trainer imports this module; only its type is needed here
    from alp.rl.trainer import Pretrainer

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


def save_checkpoint(tr: Pretrainer) -> None:
    """Write the trainer's whole state to its checkpoint path (atomically)."""
    sampler = tr.sampler
    frame_chunks = sampler.frame_store.flush() if sampler.frame_store is not None else None
    learner = tr.learner.state_dict() if tr.learner else {"ppo_optimizer": None, "reward_optimizer": None,
                                                          "normalizer": None}
    ckpt = {
        "update": tr.update, "frames": tr.frames, "config": tr.cfg,
        "models": {k: m.state_dict() for k, m in tr.nets.modules().items()},
        **learner,
        "storage": tr.storage.state_dict(),
        "rng": rng_state(tr.np_rng),
        "collector": tr.collector.state_dict() if tr.collector else None,
        "frame_chunks": frame_chunks,
        "action_log": np.concatenate(sampler.action_log) if sampler.action_log else
        np.zeros((0, tr.num_envs), np.int8),
        "code_version": tr.code_version,
        "explorers": sampler.actor.explorers.state_dict() if sampler.actor.explorers is not None else None,
        **tr.episodes.state_dict(),  # last_trajectories, restarts
    }
    if getattr(tr, "overlap", None) is not None:  # ppo.overlap: the pending rollout, the acting generator
        ckpt["overlap"] = tr.overlap.state_dict()
    atomic_save(ckpt, checkpoint_path(tr.run_dir, tr.rank))


def restore(tr: Pretrainer, ckpt: dict, obs: dict) -> None:
    """Bring a freshly built trainer (envs just reset, first observation ``obs``) to the
    state saved in ``ckpt``: weights, optimisers, envs (by replay), storage, RNGs, collector."""
    try:
        for k, m in tr.nets.modules().items():
            m.load_state_dict(ckpt["models"][k])
    except (KeyError, RuntimeError) as e:
        raise UserError(f"--resume: the checkpoint's networks do not match this config's "
                        f"({first_line(e)})") from None
    if tr.learner is not None:
        tr.learner.load_state_dict(ckpt)
    overlap = getattr(tr, "overlap", None)
    if overlap is not None:
        overlap.sync()  # the acting copy encodes the first frames below
    tr.update, tr.frames = ckpt["update"], ckpt["frames"]
    sampler = tr.sampler
    actions = ckpt["action_log"]
    replay = bool(tr.cfg["log"]["replay_on_resume"]) and len(actions) > 0
    if replay:
        t0 = time.perf_counter()
        restarts = [tuple(e) for e in (ckpt.get("restarts") or {}).get("log", [])]
        obs = sampler.replay(actions, restarts, tr.update)
        if tr.log_enabled:
            print(f"alp pretrain: replayed {len(actions)} env steps in {time.perf_counter() - t0:.1f}s", flush=True)
    sampler.action_log = [actions[i:i + tr.T] for i in range(0, len(actions), tr.T)]
    tr.storage.load_state_dict(ckpt["storage"])
    if replay:
        if not np.array_equal(sampler.obs_tensor(obs).cpu().numpy(), tr.storage.obs[0].cpu().numpy()):
            print("warning: replayed envs do not match the checkpoint; the run continues from new episodes "
                  "(not exactly as an uninterrupted run)", flush=True)
    else:
        sampler.set_first_obs(obs)  # fresh episodes: start the recurrent state and masks from scratch
    tr.episodes.load_state_dict(ckpt)
    set_rng_state(ckpt["rng"], tr.np_rng)
    if tr.collector is not None and ckpt["collector"]:
        tr.collector.load_state_dict(ckpt["collector"])
    explorers = sampler.actor.explorers
    if explorers is not None and ckpt.get("explorers"):  # after the replay, which rebuilt them
        explorers.load_state_dict(ckpt["explorers"])
    if overlap is not None:
        overlap.load_state_dict(ckpt["overlap"], tr.storage)
