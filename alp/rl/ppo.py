"""PPO update (clipped objective, DD-PPO settings) with a dict of auxiliary losses.

Each auxiliary loss is a module called as ``aux(batch, features)`` on the same recurrent
minibatch, with ``features`` ``[T+1, n, D]`` the policy backbone's features of that
minibatch's frames (carrying gradient, so a loss on them trains the shared backbone);
it returns ``{"loss": ..., **metrics}``. The updater adds ``coef * loss`` to the PPO loss
and logs everything. The inverse-dynamics loss plugs in this way.
"""
from __future__ import annotations

import contextlib
from typing import Callable, Iterable

import torch
import torch.nn as nn

from alp.config_schema import PPO as PPOConfig
from alp.models.policy import ActorCritic
from alp.rl.storage import RolloutStorage


class NonFiniteLoss(RuntimeError):
    """A loss became NaN or inf; training stops and the last good checkpoint is kept."""


def unique_params(modules: Iterable[nn.Module]) -> list[nn.Parameter]:
    seen, out = set(), []
    for m in modules:
        for p in m.parameters():
            if p.requires_grad and id(p) not in seen:
                seen.add(id(p))
                out.append(p)
    return out


class PPO:
    def __init__(self, actor_critic: ActorCritic, aux_losses: dict[str, nn.Module] | None = None,
                 aux_coefs: dict[str, float] | None = None, lr: float = 2.5e-4, eps: float = 1e-5,
                 epochs: int = 4, num_minibatches: int = 2, value_coef: float = 0.5,
                 entropy_coef: float = 0.01, max_grad_norm: float = 0.5, clip_value_loss: bool = True,
                 grad_hook: Callable[[list[nn.Parameter]], None] | None = None,
                 normalize_advantages: bool = False, autocast_device: str | None = None, clip: float = 0.1,
                 lr_anneal: bool = False, clip_anneal: bool = False):
        self.actor_critic = actor_critic
        # speed.bf16 (alp.models.precision): the backbone's and the auxiliary losses' passes run under
        # bf16 autocast on this device type; the recurrent core, the heads and PPO's loss stay fp32.
        self.autocast_device = autocast_device
        # Standardising each minibatch's advantages removes their common offset: with raw
        # advantages, an offset of either sign raises (or lowers) whatever action was sampled,
        # and a positive one lets the most frequent action take over (docs/baselines.md).
        self.normalize_advantages = bool(normalize_advantages)
        # Each frame's normalised, pooled input is prepared once per update, not once per
        # minibatch (issue 10; bit-identical), and Adam runs its fused CPU kernel.
        self.aux_losses = nn.ModuleDict(aux_losses or {})
        self.aux_coefs = {k: (aux_coefs or {}).get(k, 1.0) for k in self.aux_losses}
        self.epochs, self.num_minibatches = epochs, num_minibatches
        self.value_coef, self.entropy_coef = value_coef, entropy_coef
        self.max_grad_norm, self.clip_value_loss = max_grad_norm, clip_value_loss
        self.params = unique_params([actor_critic, self.aux_losses])
        # fused: one kernel over all tensors, 27 -> 7 ms a step
        self.optimizer = torch.optim.Adam(self.params, lr=lr, eps=eps, fused=True)
        self.grad_hook = grad_hook  # DD-PPO: all-reduce gradients across ranks

        # The schedule's start values; ``set_progress`` anneals them (see there).
        self.lr0, self.clip0 = lr, clip
        self.lr_anneal, self.clip_anneal = lr_anneal, clip_anneal

    @classmethod
    def from_config(cls, cfg: PPOConfig, actor_critic, aux_losses, aux_coefs, grad_hook=None,
                    autocast_device: str | None = None) -> "PPO":
        """PPO with the values of the typed ``ppo:`` section ``cfg``."""
        return cls(actor_critic, aux_losses, aux_coefs, lr=cfg.lr, eps=cfg.eps, epochs=cfg.epochs,
                   num_minibatches=cfg.num_minibatches, value_coef=cfg.value_coef,
                   entropy_coef=cfg.entropy_coef, max_grad_norm=cfg.max_grad_norm,
                   clip_value_loss=cfg.clip_value_loss, grad_hook=grad_hook,
                   normalize_advantages=cfg.normalize_advantages, autocast_device=autocast_device,
                   clip=cfg.clip, lr_anneal=cfg.lr_anneal, clip_anneal=cfg.clip_anneal)

    def set_progress(self, frac: float) -> tuple[float, float]:
        """PPO's own schedule: lr and clip linearly annealed to 0 over the run (DD-PPO), where
        ``frac`` in [0, 1) is the share of updates done. Sets the optimiser's lr; returns
        ``(lr, clip)`` for :meth:`update`. A pure function of ``frac``: the checkpoint's update
        count and config restore it exactly, and a resume may not change them."""
        lr = self.lr0 * (1 - frac if self.lr_anneal else 1.0)
        clip = self.clip0 * (1 - frac if self.clip_anneal else 1.0)
        for g in self.optimizer.param_groups:
            g["lr"] = lr
        return lr, clip

    def minibatch_loss(self, batch: dict, clip: float) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        ac = self.actor_critic
        T1, n = batch["obs"].shape[:2]
        with self.low_precision():
            if "inputs" in batch:  # prepared once per update (see ``update``)
                feats = ac.encode_inputs(batch["inputs"].flatten(0, 1)).view(T1, n, -1)
            else:
                feats = ac.encode(batch["obs"].flatten(0, 1)).view(T1, n, -1)  # [T+1, n, ...] -> [T+1, n, D]
        feats = feats.float()  # a no-op in fp32
        log_probs, values, entropy = ac.evaluate_actions(
            feats[:-1], batch["prev_actions"][:-1], batch["state"], batch["masks"][:-1], batch["actions"])
        ratio = torch.exp(log_probs - batch["log_probs"])
        adv = batch["advantages"]  # not normalised by default (DD-PPO)
        if self.normalize_advantages:
            adv = (adv - adv.mean()) / (adv.std() + 1e-8)
        policy_loss = -torch.min(ratio * adv, ratio.clamp(1 - clip, 1 + clip) * adv).mean()
        if self.clip_value_loss:
            v_clipped = batch["values"] + (values - batch["values"]).clamp(-clip, clip)
            value_loss = 0.5 * torch.max((values - batch["returns"]).pow(2),
                                         (v_clipped - batch["returns"]).pow(2)).mean()
        else:
            value_loss = 0.5 * (values - batch["returns"]).pow(2).mean()
        ent = entropy.mean()
        loss = policy_loss + self.value_coef * value_loss - self.entropy_coef * ent
        metrics = {"ppo/policy_loss": policy_loss.detach(), "ppo/value_loss": value_loss.detach(),
                   "ppo/entropy": ent.detach(),
                   "ppo/approx_kl": (batch["log_probs"] - log_probs).mean().detach(),
                   "ppo/clip_fraction": ((ratio - 1).abs() > clip).float().mean().detach()}
        for name, aux in self.aux_losses.items():
            with self.low_precision():
                out = aux(batch, feats)
            loss = loss + self.aux_coefs[name] * out["loss"].float()
            for k, v in out.items():
                metrics[f"{name}/{k}"] = v.detach()
        metrics["ppo/total_loss"] = loss.detach()
        return loss, metrics

    def low_precision(self):
        """bf16 autocast when ``autocast_device`` is set, else nothing."""
        if self.autocast_device is None:
            return contextlib.nullcontext()
        return torch.autocast(self.autocast_device, dtype=torch.bfloat16)

    @torch.no_grad()
    def prepare_inputs(self, obs: torch.Tensor, chunk: int = 1024) -> torch.Tensor | None:
        """``[T+1, N, H, W, 3]`` uint8 frames -> the backbone body's inputs ``[T+1, N, 3, h, w]``
        (float, channels-last), or None for a backbone without a separate input stage.

        The uint8 -> float conversion, pooling and normalisation have no parameters, so they
        are the same in every epoch: done once here instead of in each of the 4 x 2 minibatch
        passes (measured: ~110 ms of a ~470 ms minibatch step at cpu scale, 1 thread).
        """
        ac = self.actor_critic
        if not ac.has_input_stage():
            return None
        T1, N = obs.shape[:2]
        flat = obs.flatten(0, 1)
        x = torch.cat([ac.prepare_inputs(flat[i:i + chunk]) for i in range(0, flat.shape[0], chunk)])
        return x.view(T1, N, *x.shape[1:])  # a view of the channels-last [T1*N, 3, h, w]

    def update(self, storage: RolloutStorage, advantages: torch.Tensor, returns: torch.Tensor,
               clip: float, generator: torch.Generator | None = None) -> dict[str, float]:
        """``epochs`` passes of ``num_minibatches`` recurrent minibatches; returns mean metrics."""
        self.actor_critic.train()
        self.aux_losses.train()
        sums: dict[str, float] = {}
        count = 0
        first_kl = None
        inputs = self.prepare_inputs(storage.obs)  # None: a backbone without an input stage (sf_conv)
        for _ in range(self.epochs):
            for batch in storage.recurrent_minibatches(advantages, returns, self.num_minibatches, generator):
                if inputs is not None:
                    batch["inputs"] = inputs[:, batch["env_idx"]]
                loss, metrics = self.minibatch_loss(batch, clip)
                if first_kl is None:
                    # before any step: the gap between the policy that acted (eval mode, running
                    # BatchNorm statistics) and the one PPO differentiates (batch statistics)
                    first_kl = float(metrics["ppo/approx_kl"])
                if not torch.isfinite(loss):
                    raise NonFiniteLoss(f"PPO loss is {loss.item()} "
                                        f"({', '.join(f'{k}={v.item():.4g}' for k, v in metrics.items())})")
                self.optimizer.zero_grad(set_to_none=True)
                loss.backward()
                if self.grad_hook is not None:
                    self.grad_hook(self.params)
                grad_norm = nn.utils.clip_grad_norm_(self.params, self.max_grad_norm)
                self.optimizer.step()
                metrics["ppo/grad_norm"] = grad_norm.detach()
                for k, v in metrics.items():
                    sums[k] = sums.get(k, 0.0) + float(v)
                count += 1
        out = {k: v / max(count, 1) for k, v in sums.items()}
        if first_kl is not None:
            out["ppo/approx_kl_first"] = first_kl
        return out
