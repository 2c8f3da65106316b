"""Generalised Advantage Estimation as a pure tensor function (Schulman et al. 2015)."""
from __future__ import annotations

import torch


def gae(rewards: torch.Tensor, values: torch.Tensor, dones: torch.Tensor,
        gamma: float = 0.99, gae_lambda: float = 0.95) -> tuple[torch.Tensor, torch.Tensor]:
    """Advantages and returns of one rollout.

    rewards ``[T, N]``: reward of step t. values ``[T+1, N]``: V(o_t), the last row is the
    bootstrap value of the observation after the rollout. dones ``[T, N]``: 1 where step t
    ended the episode, so o_{t+1} starts a new one and V(o_{t+1}) is not bootstrapped.
    Returns ``(advantages [T, N], returns [T, N])`` with returns = advantages + V(o_t).
    """
    T = rewards.shape[0]
    not_done = 1.0 - dones.to(values.dtype)
    advantages = torch.zeros_like(rewards, dtype=values.dtype)
    last = torch.zeros_like(values[0])
    for t in reversed(range(T)):
        delta = rewards[t] + gamma * values[t + 1] * not_done[t] - values[t]
        last = delta + gamma * gae_lambda * not_done[t] * last
        advantages[t] = last
    return advantages, advantages + values[:-1]
