"""alp's exploration rewards as ``gymnasium.Wrapper``s, for any library's agent on ``alp/Doom-v0``.

The simulator's own reward is 0 on every step (``DoomEnv``); these wrappers add the rewards
alp's trainer explores with, computed by the trainer's own code:

- ``RNDRewardWrapper`` (and ``CRLRewardWrapper``): a method's intrinsic reward model, built
  from its config (``alp/configs/rnd.yaml`` at a scale) by ``build_reward_model``, trained
  online by ``RewardTrainer`` and scaled by ``RewardNormalizer``, as in ``alp pretrain``.
  Only reward models with their own encoder fit a wrapper (``reward.encoder=own``: the
  ``rnd`` and ``crl`` baselines); ``rnd_alp``'s reads the policy's backbone, which lives
  in the client's agent, not here.
- ``CoverageRewardWrapper``: the number of reachable floor cells the step newly covered,
  by ``alp.eval.maps.CoverageTracker`` (the coverage ``alp eval-policy`` and the trainer log).

``alp.envs.wrappers`` names the same classes (this module lives in ``alp.rl`` because the
import rule puts ``alp.envs`` below the code it reuses, docs/architecture.md).

Update cadence of the learned rewards (``update_every``, default the trainer's frames per
update, ``ppo.num_steps * num_envs``: 512 at the cpu scale): each step's reward is the model's
error on the new frame, r_t = r(o_{t+1}), with the model as it stands; every ``update_every``
steps the model trains on those frames (``reward.epochs`` x ``reward.num_minibatches``
minibatches of Adam at ``reward.lr``) and the normaliser's running std takes in their raw
rewards. That is one trainer rollout: its rewards come from the model before its update. So
the reward is non-stationary: a frame like those already trained on pays less. Until the
first update the running std is the normaliser's initial 1 (the raw error is the reward).
"""
from __future__ import annotations

from collections.abc import Iterable

import gymnasium as gym
import numpy as np
import torch

from alp.errors import UserError
from alp.eval.maps import CoverageTracker
from alp.models.backbone import build_backbone
from alp.rl.rewards import RewardNormalizer, RewardTrainer, build_reward_model


def frame_of(obs) -> np.ndarray:
    """The RGB frame ``[H, W, 3]`` uint8 of an observation, ``{"rgb": frame}`` or the frame (``obs="rgb"``)."""
    return obs["rgb"] if isinstance(obs, dict) else obs


class IntrinsicRewardWrapper(gym.Wrapper):
    """Adds ``coef`` x a method's intrinsic reward (its own-encoder reward model) to the reward.

    ``method``/``scale``/``overrides``: the pretraining config the model, its optimiser and
    its normalisation come from (``alp.config.load_config``). ``normalize`` None: as the
    config's ``ppo.normalize_rewards`` (``False``: raw errors). ``seed`` seeds the model's
    initial weights and its minibatch order (the process's torch RNG is left as it was).
    ``info`` gains ``intrinsic_raw`` (the model's error on the new frame), ``intrinsic``
    (the reward added) and, on the step that trained it, ``reward_model`` (its losses).
    """

    def __init__(self, env: gym.Env, method: str = "rnd", scale: str = "cpu", overrides: Iterable[str] = (),
                 update_every: int | None = None, normalize: bool | None = None, coef: float = 1.0, seed: int = 0,
                 device: str = "cpu"):
        super().__init__(env)
        from alp.config import load_config

        cfg = load_config(method, scale, list(overrides))
        r = cfg.reward
        if r.type == "none" or r.encoder != "own":
            raise UserError(f"method {method!r} has reward {r.type} on encoder {r.encoder}; valid: a method "
                            "whose reward model has its own encoder (reward.encoder=own: rnd, crl)")
        self.config, self.coef, self.device = cfg, float(coef), torch.device(device)
        self.update_every = int(update_every or cfg.ppo.num_steps * cfg.num_envs)
        if self.update_every < 2:
            raise UserError(f"update_every {update_every!r}; valid: 2 or more frames per update")
        b = cfg.model.backbone
        self.generator = torch.Generator().manual_seed(int(seed))  # minibatch order, CRL's views
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(int(seed))
            make_backbone = lambda: build_backbone(b.arch, b.width, b.norm, b.input_pool)  # noqa: E731
            dim = make_backbone().features_dim
            self.reward_model = build_reward_model(r, dim, make_backbone, None, self.generator).to(self.device)
        self.reward_trainer = RewardTrainer(self.reward_model, r.lr, r.epochs, r.num_minibatches)
        mode = cfg.ppo.normalize_rewards if normalize is None else normalize
        if mode is True:
            mode = "returns"  # as the trainer reads ppo.normalize_rewards=true
        self.normalizer = RewardNormalizer(1, cfg.ppo.gamma, mode) if mode else None
        self.offset = 0.0  # "centered": the last update's mean raw reward, subtracted from each step's
        self.updates = 0
        self._frames: list[torch.Tensor] = []
        self._raw: list[float] = []

    @torch.no_grad()
    def novelty(self, obs) -> float:
        """The model's raw reward for one observation, as it stands (no training)."""
        frame = torch.from_numpy(np.ascontiguousarray(frame_of(obs)))[None].to(self.device)
        raw, _ = self.reward_trainer.rewards(frame, None)
        return float(raw[0])

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        frame = torch.from_numpy(np.ascontiguousarray(frame_of(obs)))[None].to(self.device)
        raw, _ = self.reward_trainer.rewards(frame, None)  # r_t = r(o_{t+1})
        raw = float(raw[0])
        scaled = raw
        if self.normalizer is not None:
            scaled = float(self.normalizer.scale(torch.tensor([raw - self.offset], dtype=torch.float64)))
        self._frames.append(frame[0])
        self._raw.append(raw)
        info["intrinsic_raw"], info["intrinsic"] = raw, self.coef * scaled
        if len(self._frames) >= self.update_every:
            info["reward_model"] = self.update()
        return obs, float(reward) + self.coef * scaled, terminated, truncated, info

    def update(self) -> dict[str, float]:
        """Train the model on the frames since the last update; the normaliser takes in their raw rewards."""
        frames, raw = torch.stack(self._frames), torch.tensor(self._raw, dtype=torch.float64)
        self._frames, self._raw = [], []
        if self.normalizer is not None:
            self.normalizer(raw.view(-1, 1))  # [T, N=1]: the trainer's per-rollout update of the running std
            if self.normalizer.mode == "centered":
                self.offset = float(raw.mean())
        self.updates += 1
        return self.reward_trainer.update(frames, None, {}, generator=self.generator)


class RNDRewardWrapper(IntrinsicRewardWrapper):
    """RND novelty (the ``rnd`` baseline's reward: predictor error against a frozen random
    network, both on their own backbones), trained online; see ``IntrinsicRewardWrapper``."""

    def __init__(self, env: gym.Env, scale: str = "cpu", **kw):
        super().__init__(env, kw.pop("method", "rnd"), scale, **kw)


class CRLRewardWrapper(IntrinsicRewardWrapper):
    """CRL's reward (the ``crl`` baseline's: 1 - similarity of two augmented views, its encoder
    trained by InfoNCE online, centred and scaled); see ``IntrinsicRewardWrapper``."""

    def __init__(self, env: gym.Env, scale: str = "cpu", **kw):
        super().__init__(env, kw.pop("method", "crl"), scale, **kw)


class CoverageRewardWrapper(gym.Wrapper):
    """Adds ``coef`` x the number of free reachable floor cells (16-unit cells of the scene's
    grid) that come within ``radius`` map units of the agent for the first time this episode:
    ``CoverageTracker``'s count, so an episode's rewards sum to its covered cells less those
    of its start. ``info`` gains ``new_cells`` and ``coverage`` (share of the scene's floor)."""

    def __init__(self, env: gym.Env, coef: float = 1.0, radius: float = 64.0):
        super().__init__(env)
        self.coef, self.radius = float(coef), float(radius)
        self.tracker: CoverageTracker | None = None

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self.tracker = CoverageTracker(info["scene"], self.radius)
        self.tracker.update(info["pose"])
        info["new_cells"], info["coverage"] = 0, self.tracker.coverage
        return obs, info

    def step(self, action):
        if self.tracker is None:
            raise RuntimeError("call reset() before step()")
        obs, reward, terminated, truncated, info = self.env.step(action)
        before = self.tracker.cells
        self.tracker.update(info["pose"])
        new = self.tracker.cells - before
        info["new_cells"], info["coverage"] = new, self.tracker.coverage
        return obs, float(reward) + self.coef * new, terminated, truncated, info
