"""Acting and rollouts: how a policy picks actions, and how a rollout storage is filled.

The acting convention (``Actor``), shared by the trainer and ``alp eval-policy``: a
learned policy sees the backbone features of o_t, the previous action as a+1 (0 at an
episode's first frame), its recurrent state and a mask (0 at an episode's first frame,
which resets that state); it samples a_t from its categorical head. A ``random`` policy
draws a_t uniformly from one numpy generator; the ``map`` policy asks one occupancy-map
explorer per env, which follows the depth and pose of every frame.

``Sampler`` steps a ``DoomVectorEnv`` with an ``Actor`` for ``T`` steps, stores the
frames, features, actions and episode ends in a ``RolloutStorage``, does the episode
bookkeeping, and logs every action (replayed on resume).
"""
from __future__ import annotations

import math
import time

import numpy as np
import torch

from alp.models.policy import ActorCritic
from alp.rl.collector import label_frames
from alp.rl.episodes import EpisodeBook
from alp.rl.networks import NUM_ACTIONS
from alp.rl.storage import RolloutStorage


class Actor:
    """Chooses the actions of a batch of envs: a learned ``ActorCritic``, uniform random
    actions (``rng``), or map explorers (``explorers``, an ``ExplorerPool``).

    ``generator``: a learned policy samples from it instead of torch's global generator (None:
    the global one). Overlapped rollouts (``alp.rl.overlap``) give the acting thread its own,
    so that its draws do not interleave with the update thread's."""

    def __init__(self, actor_critic: ActorCritic | None = None, rng: np.random.Generator | None = None,
                 explorers=None, generator: torch.Generator | None = None):
        self.actor_critic, self.rng, self.explorers = actor_critic, rng, explorers
        self.generator = generator

    @torch.no_grad()
    def encode(self, rgb: torch.Tensor) -> torch.Tensor | None:
        """uint8 frames ``[n, H, W, 3]`` -> policy features ``[n, D]`` (None: no learned policy)."""
        if self.actor_critic is None:
            return None
        return self.actor_critic.encode(rgb)  # in eval mode: set by the caller once per rollout

    def act(self, feats: torch.Tensor | None, prev_actions: torch.Tensor, state: torch.Tensor, masks: torch.Tensor,
            envs: slice) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Actions for the envs ``envs`` (n of them) at one step: (actions ``[n]`` long,
        log-probs ``[n]``, values ``[n]``, new recurrent state ``[n, L, hidden]``)."""
        n = len(prev_actions)
        if self.explorers is not None:
            return torch.from_numpy(self.explorers.act(envs)), torch.zeros(n), torch.zeros(n), state
        if self.actor_critic is None:
            actions = torch.from_numpy(self.rng.integers(NUM_ACTIONS, size=n)).long()
            return actions, torch.full((n,), -math.log(NUM_ACTIONS)), torch.zeros(n), state
        if self.generator is not None:
            return self.actor_critic.act(feats, prev_actions, state, masks, generator=self.generator)
        return self.actor_critic.act(feats, prev_actions, state, masks)

    def first_inputs(self, n: int, device=None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """(previous actions, masks, recurrent state) for n episodes' first frames: no
        previous action (0), mask 0, a zero state (None without a learned policy)."""
        state = self.actor_critic.initial_state(n, device) if self.actor_critic is not None else None
        return torch.zeros(n, dtype=torch.long, device=device), torch.zeros(n, device=device), state

    @staticmethod
    def next_inputs(actions: torch.Tensor, dones: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(previous actions, masks) for the frames after ``actions``; ``dones`` ``[n]`` float
        1.0 where the step ended the episode (the frame is then the next episode's first)."""
        return torch.where(dones > 0, torch.zeros_like(actions), actions + 1), 1.0 - dones

    def episode_start(self, i: int, depth, pose) -> None:
        """Env ``i`` began an episode at ``pose`` seeing ``depth`` (only the explorers care)."""
        if self.explorers is not None:
            self.explorers.start(i, depth, pose)

    def observe(self, i: int, depth, pose, blocked) -> None:
        """Env ``i``'s new frame inside its episode (only the explorers care)."""
        if self.explorers is not None:
            self.explorers.observe(i, depth, pose, blocked)


class Sampler:
    """Fills ``storage`` with rollouts of ``envs`` (a ``DoomVectorEnv``) acted by ``actor``.

    With ``groups`` G > 1 (Sample Factory's double-buffered sampling) the envs are split
    into G slices: while one slice's workers simulate, the policy encodes the other
    slice's new frames and acts for it, so simulation and inference overlap. With G = 1
    it is the plain loop (act for all, step all, encode all).
    """

    def __init__(self, envs, actor: Actor, storage: RolloutStorage, episodes: EpisodeBook, groups: int,
                 device: torch.device):
        self.envs, self.actor, self.storage, self.episodes, self.device = envs, actor, storage, episodes, device
        self.num_envs, self.T = storage.num_envs, storage.num_steps
        n = self.num_envs // groups
        self.env_slices = [slice(g * n, (g + 1) * n) for g in range(groups)]
        self.action_log: list[np.ndarray] = []  # [T, N] int8 per rollout, replayed on resume
        self.frame_store = None  # a FrameStore records every acted frame (record_frames.enabled)
        self.rollout_state = storage.state  # the recurrent state after the last rollout

    def obs_tensor(self, obs: dict) -> torch.Tensor:
        return torch.from_numpy(np.ascontiguousarray(obs["rgb"])).to(self.device)

    def reset(self) -> dict:
        """Reset every env (the workers were seeded at start) and start its episode; returns obs."""
        obs, infos = self.envs.reset()
        everyone = np.ones(self.num_envs, bool)
        self.episodes.track_ids(infos)
        self.episodes.start(infos, everyone)
        self._feed_explorers(infos, everyone, 0)
        return obs

    def set_first_obs(self, obs: dict) -> None:
        """Row 0 of the storage: ``obs`` as every env's first frame, with no previous action or state."""
        s = self.storage
        if self.actor.actor_critic is not None:
            self.actor.actor_critic.eval()
        rgb = self.obs_tensor(obs)
        s.obs[0] = rgb
        s.prev_actions[0], s.masks[0], _ = self.actor.first_inputs(self.num_envs, self.device)
        if s.features is not None:
            s.features[0] = self.actor.encode(rgb)
        s.state.zero_()

    def rollout(self, update: int, collect: bool, timing: dict) -> list[dict]:
        """Fill the storage with ``T`` steps of every env; returns the labelled frames of
        every step when ``collect`` (for the ``Collector``), else []. Adds seconds to
        ``timing["act"]`` and ``timing["env"]``."""
        # eval mode (BatchNorm statistics) once per rollout: Module.eval() walks every
        # submodule, ~0.2 ms, more than a small policy step's own arithmetic
        if self.actor.actor_critic is not None:
            self.actor.actor_critic.eval()
        state = self.storage.state.clone()
        frames: list[dict] = []
        actions_log = np.zeros((self.T, self.num_envs), np.int8)
        step0 = sum(len(a) for a in self.action_log)  # index of this rollout's first vector step
        pending: dict[int, tuple] = {}
        for t in range(self.T):
            for g, sl in enumerate(self.env_slices):
                if g in pending:
                    self._finish_step(pending.pop(g), sl, step0, update, frames if collect else None, timing)
                pending[g] = self._act_and_send(t, sl, state, actions_log, timing)
        for g, sl in enumerate(self.env_slices):
            self._finish_step(pending.pop(g), sl, step0, update, frames if collect else None, timing)
        self.action_log.append(actions_log)
        self.rollout_state = state
        return frames

    def _act_and_send(self, t: int, sl: slice, state: torch.Tensor, actions_log: np.ndarray, timing: dict):
        """Act for envs ``sl`` at step t and send the actions to their workers (``state`` is updated in place)."""
        t0 = time.perf_counter()
        s = self.storage
        feats = s.features[t, sl] if s.features is not None else None
        actions, log_probs, values, state[sl] = self.actor.act(feats, s.prev_actions[t, sl], state[sl],
                                                               s.masks[t, sl], sl)
        a_np = actions.cpu().numpy()
        actions_log[t, sl] = a_np
        if self.frame_store is not None:
            self.frame_store.add(s.obs[t, sl].cpu().numpy(), a_np, np.arange(self.num_envs)[sl],
                                 self.episodes.episode_ids[sl], self.episodes.steps[sl])
        t1 = time.perf_counter()
        self.envs.step_send(a_np, sl)
        timing["act"] += t1 - t0
        timing["env"] += time.perf_counter() - t1  # sending counts as simulation time, as receiving does
        return t, actions, log_probs, values

    def _finish_step(self, pending: tuple, sl: slice, step0: int, update: int, frames: list | None,
                     timing: dict) -> None:
        """Receive envs ``sl``'s step t, do its bookkeeping, encode the new frames, store it all."""
        t, actions, log_probs, values = pending
        t0 = time.perf_counter()
        obs, _, term, trunc, infos = self.envs.step_recv(sl)
        t1 = time.perf_counter()
        dones = np.logical_or(term, trunc)
        self._observe(infos, dones, sl.start, step0 + t, update)
        if frames is not None:
            frames.extend(label_frames(obs, infos))
        done_t = torch.from_numpy(dones.astype(np.float32)).to(self.device)
        rgb = self.obs_tensor(obs)
        prev, masks = Actor.next_inputs(actions, done_t)
        self.storage.insert(obs=rgb, masks=masks, prev_actions=prev, actions=actions, log_probs=log_probs,
                            values=values, dones=done_t, features=self.actor.encode(rgb), t=t, cols=sl)
        timing["env"] += t1 - t0
        timing["act"] += time.perf_counter() - t1

    def _observe(self, infos: dict, dones: np.ndarray, offset: int, step_index: int, update: int,
                 replaying: bool = False) -> None:
        """Episode bookkeeping of vector step ``step_index`` for the envs ``offset ..``."""
        self.episodes.track_ids(infos, slice(offset, offset + len(dones)))
        self.episodes.observe(infos, dones, offset, step_index, update, replaying)
        self._feed_explorers(infos, dones, offset)

    def _feed_explorers(self, infos: dict, starts: np.ndarray, offset: int) -> None:
        """Show the map explorers the new frames of the envs ``offset ..``: a first frame
        where ``starts`` (an episode began), else the next frame of the running episode."""
        if self.actor.explorers is None:
            return  # the other policies need no depth: do not make the workers decode it
        for j in range(len(starts)):
            if starts[j]:
                self.actor.episode_start(offset + j, infos["depth"][j], infos["pose"][j])
            else:
                self.actor.observe(offset + j, infos["depth"][j], infos["pose"][j], infos["blocked"][j])

    def state_dict(self) -> dict:
        """The rollouts' part of a checkpoint: the recorded frames' chunk count (the frame store is
        flushed first), every action taken so far (replayed on resume) and the map explorers."""
        explorers = self.actor.explorers
        return {"frame_chunks": self.frame_store.flush() if self.frame_store is not None else None,
                "action_log": np.concatenate(self.action_log) if self.action_log else
                np.zeros((0, self.num_envs), np.int8),
                "explorers": explorers.state_dict() if explorers is not None else None}

    def load_state_dict(self, d: dict) -> None:
        """The action log and the explorers, after the replay (which rebuilt the explorers' maps)."""
        actions = d["action_log"]
        self.action_log = [actions[i:i + self.T] for i in range(0, len(actions), self.T)]
        if self.actor.explorers is not None and d.get("explorers"):
            self.actor.explorers.load_state_dict(d["explorers"])

    def replay(self, actions: np.ndarray, restarts: list[tuple[int, int]], update: int) -> dict:
        """Step the freshly reset envs through the recorded ``actions`` ``[steps, N]`` (episode
        bookkeeping included), killing a worker before the step at which the run lost it
        (``restarts``: (step, env) pairs), so the same restart happens again. Returns the
        last observation."""
        kills: dict[int, list[int]] = {}
        for step, env in restarts:
            kills.setdefault(int(step), []).append(int(env))
        obs = None
        for j, a in enumerate(actions):
            for env in kills.get(j, ()):
                self.envs.kill_worker(env)
            obs, _, term, trunc, infos = self.envs.step(a.astype(np.int64))
            self._observe(infos, np.logical_or(term, trunc), 0, j, update, replaying=True)
        self.episodes.finished = []
        return obs
