"""The update after each rollout: intrinsic rewards, GAE, PPO (+ auxiliary losses), reward model.

The learner owns the optimisers (PPO's, which also steps the IDM/CPC heads and the
shared backbone, and the reward model's own) and the reward normaliser. A method
without a learned policy (``method.policy`` random or map) has no learner.
"""
from __future__ import annotations

import time

import torch

from alp.config_schema import Pretrain
from alp.protocol import NUM_ACTIONS
from alp.rl import distributed as ddp
from alp.rl.rewards import RewardNormalizer, RewardTrainer
from alp.rl.networks import Networks
from alp.rl.ppo import PPO
from alp.models.precision import autocast_device
from alp.rl.returns import gae
from alp.rl.storage import RolloutStorage


class Learner:
    def __init__(self, cfg: Pretrain, nets: Networks, num_envs: int, device: torch.device, distributed: bool):
        self.cfg, self.nets, self.device = cfg, nets, device
        self.distributed = distributed
        grad_hook = ddp.all_reduce_grads if distributed else None
        self.ppo = PPO.from_config(cfg.ppo, nets.actor_critic, nets.aux_losses,
                                   {name: loss.coef for name, loss in nets.aux_losses.items()},
                                   grad_hook,
                                   autocast_device=autocast_device(device, cfg.speed.bf16))
        self.reward_trainer = None
        if nets.reward_model is not None:
            r = cfg.reward
            self.reward_trainer = RewardTrainer(nets.reward_model, r.lr, r.epochs, r.num_minibatches, None, grad_hook)
        norm = cfg.ppo.normalize_rewards
        self.normalizer = RewardNormalizer(num_envs, cfg.ppo.gamma, mode=norm if isinstance(norm, str) else "returns")

    def update(self, s: RolloutStorage, state: torch.Tensor, frac: float, timing: dict) -> dict[str, float]:
        """One update from the filled storage ``s`` (``state``: the recurrent state after its
        last step); ``frac`` in [0, 1) is the share of the run done, for the annealed
        schedules. Adds its seconds to ``timing["reward"]`` and ``timing["update"]``."""
        pcfg = self.cfg.ppo
        T, N = s.num_steps, s.num_envs
        t0 = time.perf_counter()
        metrics: dict[str, float] = {}
        s.values[-1] = self.nets.actor_critic.value(s.features[-1], s.prev_actions[-1], state, s.masks[-1])
        frames = s.obs[1:].flatten(0, 1)                                   # [T, N, H, W, 3] -> [T*N, ...]
        feats = s.features[1:].flatten(0, 1)                               # [T*N, D]
        cache = {}
        if self.reward_trainer is not None:
            raw, cache = self.reward_trainer.rewards(frames, feats)
            raw = raw.view(T, N)                                           # r_t = r(o_{t+1})
            metrics["reward/intrinsic_raw"] = float(raw.mean())
            rewards = self.normalizer(raw.cpu()).to(self.device) if pcfg.normalize_rewards else raw
            metrics["reward/intrinsic"] = float(rewards.mean())
        else:
            rewards = torch.zeros(T, N, device=self.device)
        s.rewards.copy_(rewards)
        advantages, returns = gae(s.rewards, s.values, s.dones, pcfg.gamma, pcfg.gae_lambda)
        # a policy that collapses to one action shows here first (issue 11: CRL's spin)
        metrics["policy/advantage_mean"] = float(advantages.mean())
        metrics["policy/advantage_std"] = float(advantages.std())
        for a in range(NUM_ACTIONS):
            metrics[f"policy/action_share_{a}"] = float((s.actions == a).float().mean())
        t1 = time.perf_counter()
        lr, clip = self.ppo.set_progress(frac)
        metrics.update(self.ppo.update(s, advantages, returns, clip))
        metrics["ppo/lr"], metrics["ppo/clip"] = lr, clip
        if self.reward_trainer is not None:
            rm = self.reward_trainer.update(frames, feats, cache)
            metrics.update({f"reward/{k}": v for k, v in rm.items()})
        if hasattr(self.nets.reward_model, "after_update"):  # a momentum encoder follows M_repr
            self.nets.reward_model.after_update()
        if self.distributed:
            for m in self.nets.modules().values():
                ddp.all_reduce_buffers(m)
        timing["reward"] += t1 - t0
        timing["update"] += time.perf_counter() - t1
        return metrics

    def state_dict(self) -> dict:
        return {"ppo_optimizer": self.ppo.optimizer.state_dict(),
                "reward_optimizer": self.reward_trainer.optimizer.state_dict() if self.reward_trainer else None,
                "normalizer": self.normalizer.state_dict()}

    def load_state_dict(self, d: dict) -> None:
        if d["ppo_optimizer"]:
            self.ppo.optimizer.load_state_dict(d["ppo_optimizer"])
        if self.reward_trainer and d["reward_optimizer"]:
            self.reward_trainer.optimizer.load_state_dict(d["reward_optimizer"])
        self.normalizer.load_state_dict(d["normalizer"])
