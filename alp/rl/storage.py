"""Rollout storage with T+1 buffers; minibatches split by env so LSTM sequences stay whole."""
from __future__ import annotations

from typing import Iterator

import torch


class RolloutStorage:
    """One rollout of ``num_steps`` steps from ``num_envs`` envs.

    Row t of ``obs``/``masks``/``prev_actions``/``features`` describes o_t (row 0 is the last
    observation of the previous rollout); row t of ``actions``/``rewards``/``dones`` the step
    taken from o_t. ``masks[t] = 0`` where o_t is the first frame of an episode, and then
    ``dones[t-1] = 1``. ``prev_actions`` holds a+1 of the action that led to o_t (0 = none).
    ``state`` is the LSTM state before o_0, the only one recurrent minibatches need.
    """

    def __init__(self, num_steps: int, num_envs: int, obs_shape: tuple[int, int, int],
                 hidden_size: int, features_dim: int | None = None, device="cpu", state_layers: int = 2):
        T, N = num_steps, num_envs
        self.num_steps, self.num_envs = T, N
        self.obs = torch.zeros(T + 1, N, *obs_shape, dtype=torch.uint8, device=device)  # [T+1, N, H, W, 3]
        self.masks = torch.zeros(T + 1, N, device=device)
        self.prev_actions = torch.zeros(T + 1, N, dtype=torch.long, device=device)
        self.values = torch.zeros(T + 1, N, device=device)
        self.features = (torch.zeros(T + 1, N, features_dim, device=device)
                         if features_dim else None)
        self.actions = torch.zeros(T, N, dtype=torch.long, device=device)
        self.log_probs = torch.zeros(T, N, device=device)
        self.rewards = torch.zeros(T, N, device=device)
        self.dones = torch.zeros(T, N, device=device)
        self.state = torch.zeros(N, state_layers, hidden_size, device=device)  # [N, L, hidden]
        self.step = 0

    def insert(self, *, obs: torch.Tensor, masks: torch.Tensor, prev_actions: torch.Tensor,
               actions: torch.Tensor, log_probs: torch.Tensor, values: torch.Tensor,
               dones: torch.Tensor, features: torch.Tensor | None = None, t: int | None = None,
               cols: slice = slice(None)) -> None:
        """Store step t (action, log_prob, value of o_t, done) and o_{t+1} with its mask.

        Without ``t`` it is the next step and the counter advances; with ``t`` and ``cols``
        it fills those envs' columns of step t (env groups stepped in turn).
        """
        advance = t is None
        t = self.step if advance else t
        self.actions[t, cols] = actions
        self.log_probs[t, cols] = log_probs
        self.values[t, cols] = values
        self.dones[t, cols] = dones
        self.obs[t + 1, cols] = obs
        self.masks[t + 1, cols] = masks
        self.prev_actions[t + 1, cols] = prev_actions
        if features is not None and self.features is not None:
            self.features[t + 1, cols] = features
        if advance:
            self.step = t + 1

    def after_update(self, state: torch.Tensor) -> None:
        """The last observation becomes row 0 of the next rollout; ``state`` is the LSTM state."""
        self.obs[0] = self.obs[-1]
        self.masks[0] = self.masks[-1]
        self.prev_actions[0] = self.prev_actions[-1]
        if self.features is not None:
            self.features[0] = self.features[-1]
        self.state.copy_(state)
        self.step = 0

    def continue_from(self, prev: "RolloutStorage", state: torch.Tensor) -> None:
        """Row 0 from ``prev``'s last row and ``state`` as the recurrent state: ``after_update``
        across two storages (overlapped rollouts fill one while the update reads the other)."""
        self.obs[0] = prev.obs[-1]
        self.masks[0] = prev.masks[-1]
        self.prev_actions[0] = prev.prev_actions[-1]
        if self.features is not None:
            self.features[0] = prev.features[-1]
        self.state.copy_(state)
        self.step = 0

    BUFFERS = ("obs", "masks", "prev_actions", "values", "features", "actions", "log_probs", "rewards", "dones",
               "state")

    def full_state_dict(self) -> dict:
        """Every buffer: a filled rollout that its update has not read yet (overlapped rollouts'
        checkpoints hold it; ``state_dict`` is the boundary's row 0 alone)."""
        return {k: None if getattr(self, k) is None else getattr(self, k).clone() for k in self.BUFFERS}

    def load_full_state_dict(self, d: dict) -> None:
        for k in self.BUFFERS:
            if d.get(k) is not None and getattr(self, k) is not None:
                getattr(self, k).copy_(d[k])
        self.step = 0

    def recurrent_minibatches(self, advantages: torch.Tensor, returns: torch.Tensor, num_minibatches: int,
                              generator: torch.Generator | None = None) -> Iterator[dict]:
        """Yield dicts over a random split of the envs; tensors keep ``[T(+1), n, ...]``."""
        N = self.num_envs
        if num_minibatches > N:
            raise ValueError(f"num_minibatches {num_minibatches} > num_envs {N}: each needs an env")
        perm = torch.randperm(N, generator=generator)
        for idx in perm.chunk(num_minibatches):
            idx = idx.to(self.obs.device)
            yield {
                "env_idx": idx,
                "obs": self.obs[:, idx],                    # [T+1, n, H, W, 3]
                "masks": self.masks[:, idx],                # [T+1, n]
                "prev_actions": self.prev_actions[:, idx],  # [T+1, n]
                "actions": self.actions[:, idx],            # [T, n]
                "log_probs": self.log_probs[:, idx],
                "values": self.values[:-1, idx],
                "dones": self.dones[:, idx],
                "advantages": advantages[:, idx],
                "returns": returns[:, idx],
                "state": self.state[idx],                   # [n, L, hidden]
            }

    def state_dict(self) -> dict:
        """Row 0 and the LSTM state: all a rollout boundary needs to continue."""
        d = {k: getattr(self, k)[0].clone() for k in ("obs", "masks", "prev_actions")}
        d["features"] = self.features[0].clone() if self.features is not None else None
        d["state"] = self.state.clone()
        return d

    def load_state_dict(self, d: dict) -> None:
        """Restore row 0 (and the LSTM state) saved by ``state_dict`` at a rollout boundary."""
        for k, v in d.items():
            if v is None or getattr(self, k) is None:
                continue
            if k == "state":
                self.state.copy_(v)
            else:
                getattr(self, k)[0].copy_(v)
        self.step = 0
