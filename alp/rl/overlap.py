"""Overlapped rollouts (``ppo.overlap``): the envs collect rollout u+1 while the learner updates on rollout u.

On a CPU, acting (the policy's forward pass in the main thread, the simulators in their
worker processes) and learning otherwise take turns, so one of them always waits. Here the
update runs in a background thread (torch releases the GIL inside its ops) and the main
thread acts with a frozen copy of the policy (``acting``), which takes the learner's weights
after each update. Rollout u+1 is therefore acted by the weights from before update u: a
policy lag of one update, which PPO's ratio absorbs (it divides by the log-probs that the
acting copy recorded).

What each rollout sees is fixed by this order, whatever the threads' timing:

- rollout 0 is acted by the initial weights alone; rollout u+1 (u >= 0) by the weights after
  u updates, while update u runs on rollout u;
- update u is today's update on rollout u: the values, features and recurrent states it reads
  are the acting copy's (those recorded during the rollout); its intrinsic rewards come from the
  reward model as it stands before its own update u, normalised by the normaliser as it stands
  after rollout u-1, exactly as without overlap; the IDM windows are rollout u's;
- the labelled frames of rollout u are collected (in the main thread, while update u runs)
  at the collection event of update u, as without overlap;
- random draws do not interleave: the acting copy samples its actions from a generator of its
  own (``generator``, seeded from the run's seed), the update thread uses torch's global one,
  and numpy's (the collector's) is drawn in the main thread only. So a seeded run gives the same
  result on every run, and a resumed run the same as an uninterrupted one.

A checkpoint is written at a sync point (update u done, weights synced, rollout u+1 filled and
not yet learned from): it holds rollout u+1's whole storage, its final recurrent state and its
finished episodes (``state_dict``), so a resume continues with update u+1 exactly.
"""
from __future__ import annotations

import copy
from concurrent.futures import Future, ThreadPoolExecutor

import torch

from alp.models.policy import ActorCritic
from alp.rl.storage import RolloutStorage


class Overlap:
    """The acting copy of ``actor_critic``, its generator, the two storages and the update thread.

    ``storage`` is the trainer's; a second one like it is made, so that the sampler fills one
    while the update reads the other. ``learner_threads``: torch threads of the update thread
    (torch's thread count is per thread, so the acting thread keeps its own)."""

    def __init__(self, actor_critic: ActorCritic, storage: RolloutStorage, learner_threads: int, seed: int):
        self.learner_net = actor_critic
        self.acting = copy.deepcopy(actor_critic).requires_grad_(False)
        self.generator = torch.Generator().manual_seed(int(seed))
        self.storages = (storage, copy.deepcopy(storage))
        self.learner_threads = int(learner_threads)
        self.pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="alp-update")
        # The rollout filled and not yet learned from: (its storage, the recurrent state after
        # it, what its update logs: finished episodes and collection counts); None before the
        # first rollout and after the last update.
        self.pending: tuple[RolloutStorage, torch.Tensor, dict] | None = None

    def other(self, storage: RolloutStorage) -> RolloutStorage:
        """The storage that is not ``storage``."""
        return self.storages[1] if storage is self.storages[0] else self.storages[0]

    def submit(self, fn, *args) -> Future:
        """Run ``fn(*args)`` in the update thread, on ``learner_threads`` torch threads."""
        def job():
            torch.set_num_threads(self.learner_threads)
            return fn(*args)
        return self.pool.submit(job)

    @torch.no_grad()
    def sync(self) -> None:
        """The acting copy takes the learner's weights and BatchNorm statistics (in place)."""
        self.acting.load_state_dict(self.learner_net.state_dict())

    def state_dict(self) -> dict:
        """The pending rollout and the acting generator (taken at a sync point)."""
        pending = None
        if self.pending is not None:
            s, state, logs = self.pending
            pending = {"storage": s.full_state_dict(), "state_after": state.clone(), "logs": logs}
        return {"pending": pending, "generator": self.generator.get_state()}

    def load_state_dict(self, d: dict, storage: RolloutStorage) -> None:
        """Restore ``state_dict``; ``storage`` is the one the next rollout fills (its row 0
        already restored), so the pending rollout goes into the other one."""
        self.generator.set_state(d["generator"])
        p = d.get("pending")
        if p is None:
            self.pending = None
            return
        held = self.other(storage)
        held.load_full_state_dict(p["storage"])
        self.pending = (held, p["state_after"].clone(), p["logs"])

    def close(self) -> None:
        self.pool.shutdown(wait=True)
