"""Auxiliary losses added to each PPO minibatch (they train the backbone beside PPO): the
inverse-dynamics loss (``IDMLoss``, the paper's ALP) and CPC (``CPCAuxLoss``, contrastive
ALP), the episode-bounded windows both draw from, and the table that builds them.

Adding an auxiliary loss is one class and one entry in ``AUX_LOSSES``: a module with
``from_config(cfg, features_dim, make_backbone)`` (the whole typed config; None when the config does
not ask for it), a ``coef`` (its weight in the PPO loss, read from its own section), and
``forward(batch, feats) -> {"loss": ..., other metrics}`` on a recurrent minibatch (``feats``:
the policy backbone's features ``[T+1, n, D]``). Its metrics are logged as ``NAME/KEY``
(docs/architecture.md).
"""
from __future__ import annotations

import torch
import torch.nn as nn

from alp.config_schema import Pretrain
from alp.models.heads import IDMHead, mlp
from alp.models.policy import encode_rgb
from alp.protocol import NUM_ACTIONS
from alp.rl.contrastive import masked_info_nce


def idm_windows(dones: torch.Tensor, k: int, num_frames: int | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Start indices of the k+1-frame windows o_t..o_{t+k} that stay inside one episode.

    ``dones`` ``[T, N]`` (step t ended the episode, so o_{t+1} is a new episode's first frame);
    frames are o_0..o_T. A window starting at t is valid iff dones[t..t+k-1] are all 0.
    (The original code sliced windows from the flat rollout and so let them cross episode
    ends; here they never do.) Returns ``(t_idx, n_idx)``, each ``[W]``.
    """
    T, N = dones.shape
    frames = T + 1 if num_frames is None else num_frames
    if frames < k + 1:
        return torch.zeros(0, dtype=torch.long), torch.zeros(0, dtype=torch.long)
    starts = frames - k  # t in [0, frames-k)
    d = dones[: frames - 1].float()
    # crossings[t] = number of episode ends among steps t..t+k-1
    csum = torch.cat([torch.zeros(1, N, device=d.device), d.cumsum(0)])  # [frames, N]
    crossings = csum[k:k + starts] - csum[:starts]                       # [starts, N]
    t_idx, n_idx = (crossings == 0).nonzero(as_tuple=True)
    return t_idx, n_idx


class IDMLoss(nn.Module):
    """Inverse-dynamics auxiliary loss on a recurrent minibatch (k+1-frame windows, one episode each).

    With ``encoder`` None it uses the policy backbone features handed in by PPO (so IDM
    gradient reaches the shared ``M_repr``); otherwise it encodes the frames with its own
    backbone (``rnd_alp_idm``: a separate network trained only by IDM).
    """

    def __init__(self, features_dim: int, k: int = 8, num_actions: int = 3, encoder: nn.Module | None = None,
                 proj_hidden: int = 512, proj_dim: int = 512, pred_hidden: int = 512, max_windows: int = 0):
        super().__init__()
        self.k = k
        self.head = IDMHead(features_dim, k, num_actions, proj_hidden, proj_dim, pred_hidden)
        self.encoder = encoder
        self.max_windows = max_windows  # 0: use every valid window
        self.coef = 1.0  # its weight in the PPO loss (idm.coef)

    @classmethod
    def from_config(cls, cfg: Pretrain, features_dim: int, make_backbone) -> "IDMLoss | None":
        """From the config's ``idm:`` section (None when ``enabled`` is false); ``encoder: own``
        builds its own backbone with ``make_backbone()``."""
        icfg = cfg.idm
        if not icfg.enabled:
            return None
        enc = make_backbone() if icfg.encoder == "own" else None
        loss = cls(features_dim, icfg.k, NUM_ACTIONS, enc, icfg.proj_hidden, icfg.proj_dim, icfg.pred_hidden,
                   icfg.max_windows)
        loss.coef = icfg.coef
        return loss

    def forward(self, batch: dict, feats: torch.Tensor | None) -> dict[str, torch.Tensor]:
        obs = batch["obs"]  # [T+1, n, H, W, 3]
        T1, n = obs.shape[:2]
        if self.encoder is not None:
            feats = encode_rgb(self.encoder, obs.flatten(0, 1)).view(T1, n, -1)
        t_idx, n_idx = idm_windows(batch["dones"], self.k)
        if t_idx.numel() == 0:
            zero = feats.sum() * 0.0
            return {"loss": zero, "accuracy": zero.detach(), "windows": zero.detach()}
        if self.max_windows and t_idx.numel() > self.max_windows:
            keep = torch.randperm(t_idx.numel())[: self.max_windows]
            t_idx, n_idx = t_idx[keep], n_idx[keep]
        offs = torch.arange(self.k + 1, device=feats.device)
        tt = t_idx[:, None] + offs                                   # [W, k+1]
        actions = batch["actions"][tt[:, :-1], n_idx[:, None]]       # [W, k]
        # the projection MLP once per frame, not once per window position (issue 10): same values
        z = self.head.proj(feats)                                    # [T+1, n, D] -> [T+1, n, P]
        out = self.head.loss(None, actions, window_z=z[tt, n_idx[:, None]])  # windows [W, k+1, P]
        out["windows"] = torch.tensor(float(t_idx.numel()))
        return out


class CPCAuxLoss(nn.Module):
    """CPC on a recurrent minibatch: ``forward(batch, feats)`` with feats ``[T+1, n, D]``.

    A frame and a frame 1..``max_offset`` steps later in the same episode are a positive pair;
    the anchor's projection goes through a forward-prediction MLP and is scored by dot product
    against every positive of the sample; candidates from the anchor's own env (other than its
    positive) are masked, so the negatives come from the other envs of the minibatch."""

    def __init__(self, features_dim: int, proj_hidden: int = 256, proj_dim: int = 128, pred_hidden: int = 256,
                 max_offset: int = 4, max_anchors: int = 256):
        super().__init__()
        self.proj = mlp([features_dim, proj_hidden, proj_dim])
        self.pred = mlp([proj_dim, pred_hidden, proj_dim])
        self.max_offset, self.max_anchors = int(max_offset), int(max_anchors)
        self.coef = 1.0  # its weight in the PPO loss (contrastive.coef)

    @classmethod
    def from_config(cls, cfg: Pretrain, features_dim: int, make_backbone) -> "CPCAuxLoss | None":
        """From the config's ``contrastive:`` section (contrastive ALP, issue 11: CPC on ``M_repr``
        beside IDM); None when the section is absent or its ``type`` is none."""
        ccfg = cfg.contrastive
        if ccfg is None or ccfg.type == "none":  # the schema allows cpc and none (unset: none)
            return None
        loss = cls(features_dim, ccfg.proj_hidden, ccfg.proj_dim, ccfg.pred_hidden, ccfg.max_offset, ccfg.max_anchors)
        loss.coef = ccfg.coef
        return loss

    def forward(self, batch: dict, feats: torch.Tensor) -> dict[str, torch.Tensor]:
        t_all, n_all, k_all = [], [], []
        for k in range(1, self.max_offset + 1):  # every (t, env, k) whose o_t, o_{t+k} share an episode
            t_idx, n_idx = idm_windows(batch["dones"], k)
            t_all.append(t_idx)
            n_all.append(n_idx)
            k_all.append(torch.full_like(t_idx, k))
        t, n, k = (torch.cat(v).to(feats.device) for v in (t_all, n_all, k_all))
        if t.numel() < 2 or n.unique().numel() < 2:  # no negative from another env
            zero = feats.sum() * 0.0
            return {"loss": zero, "accuracy": zero.detach(), "chance": zero.detach() + 1.0}
        keep = torch.randperm(t.numel(), device=feats.device)[: self.max_anchors]
        t, n, k = t[keep], n[keep], k[keep]
        q = self.pred(self.proj(feats[t, n]))
        z = self.proj(feats[t + k, n])
        return masked_info_nce(q, z, n)


# config name -> class, in the order their parameters join PPO's optimiser
AUX_LOSSES: dict[str, type] = {"idm": IDMLoss, "cpc": CPCAuxLoss}


def build_aux_losses(cfg: Pretrain, features_dim: int, make_backbone) -> dict[str, nn.Module]:
    """The auxiliary losses a config asks for, by name, in ``AUX_LOSSES``'s order."""
    out = {}
    for name, cls in AUX_LOSSES.items():
        loss = cls.from_config(cfg, features_dim, make_backbone)
        if loss is not None:
            out[name] = loss
    return out
