"""PPO update (clipped objective, DD-PPO settings) with a dict of auxiliary losses.

Each auxiliary loss is a module called as ``aux(batch, features)`` on the same recurrent
minibatch, with ``features`` ``[T+1, n, D]`` the policy backbone's features of that
minibatch's frames (carrying gradient, so a loss on them trains the shared backbone);
it returns ``{"loss": ..., **metrics}``. The updater adds ``coef * loss`` to the PPO loss
and logs everything. The inverse-dynamics loss plugs in this way.
"""
from __future__ import annotations

from typing import Callable, Iterable

import torch
import torch.nn as nn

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
                 grad_hook: Callable[[list[nn.Parameter]], None] | None = None):
        self.actor_critic = actor_critic
        self.aux_losses = nn.ModuleDict(aux_losses or {})
        self.aux_coefs = {k: (aux_coefs or {}).get(k, 1.0) for k in self.aux_losses}
        self.epochs, self.num_minibatches = epochs, num_minibatches
        self.value_coef, self.entropy_coef = value_coef, entropy_coef
        self.max_grad_norm, self.clip_value_loss = max_grad_norm, clip_value_loss
        self.params = unique_params([actor_critic, self.aux_losses])
        self.optimizer = torch.optim.Adam(self.params, lr=lr, eps=eps)
        self.grad_hook = grad_hook  # DD-PPO: all-reduce gradients across ranks

    @classmethod
    def from_config(cls, cfg: dict, actor_critic, aux_losses, aux_coefs, grad_hook=None) -> "PPO":
        return cls(actor_critic, aux_losses, aux_coefs, lr=cfg["lr"], eps=cfg["eps"], epochs=cfg["epochs"],
                   num_minibatches=cfg["num_minibatches"], value_coef=cfg["value_coef"],
                   entropy_coef=cfg["entropy_coef"], max_grad_norm=cfg["max_grad_norm"],
                   clip_value_loss=cfg["clip_value_loss"], grad_hook=grad_hook)

    def minibatch_loss(self, batch: dict, clip: float) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        ac = self.actor_critic
        T1, n = batch["obs"].shape[:2]
        feats = ac.encode(batch["obs"].flatten(0, 1)).view(T1, n, -1)  # [T+1, n, ...] -> [T+1, n, D]
        log_probs, values, entropy = ac.evaluate_actions(
            feats[:-1], batch["prev_actions"][:-1], batch["state"], batch["masks"][:-1], batch["actions"])
        ratio = torch.exp(log_probs - batch["log_probs"])
        adv = batch["advantages"]  # not normalised (DD-PPO)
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
            out = aux(batch, feats)
            loss = loss + self.aux_coefs[name] * out["loss"]
            for k, v in out.items():
                metrics[f"{name}/{k}"] = v.detach()
        metrics["ppo/total_loss"] = loss.detach()
        return loss, metrics

    def update(self, storage: RolloutStorage, advantages: torch.Tensor, returns: torch.Tensor,
               clip: float, generator: torch.Generator | None = None) -> dict[str, float]:
        """``epochs`` passes of ``num_minibatches`` recurrent minibatches; returns mean metrics."""
        self.actor_critic.train()
        self.aux_losses.train()
        sums: dict[str, float] = {}
        count = 0
        for _ in range(self.epochs):
            for batch in storage.recurrent_minibatches(advantages, returns, self.num_minibatches, generator):
                loss, metrics = self.minibatch_loss(batch, clip)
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
        return {k: v / max(count, 1) for k, v in sums.items()}
