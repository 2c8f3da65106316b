"""Contrastive pieces of the contrastive ALP variants (paper appendix C).

* :func:`masked_info_nce`: InfoNCE with the anchor's own env masked out of the negatives,
  for CPC (``alp.rl.aux_losses.CPCAuxLoss``, ``rnd_alp_cpc``) and ``alp.ssl``'s CPC.
* :class:`MomentumEncoder`: a slow exponential moving average of the policy backbone
  (He et al. 2020), which the variants' intrinsic rewards read instead of the backbone.
"""
from __future__ import annotations

import copy

import torch
import torch.nn as nn
import torch.nn.functional as F



def masked_info_nce(q: torch.Tensor, z: torch.Tensor, group: torch.Tensor, temperature: float = 1.0,
                    normalize: bool = False) -> dict[str, torch.Tensor]:
    """InfoNCE of anchors ``q`` [B, P] against positives ``z`` [B, P] (pair i is (q_i, z_i)).

    Candidate j of anchor i is masked when ``group[j] == group[i]`` and j != i (same env:
    not a negative). Returns loss, accuracy and chance (a uniform guess among each
    anchor's candidates, averaged).
    """
    if normalize:
        q, z = F.normalize(q, dim=1), F.normalize(z, dim=1)
    B = q.shape[0]
    logits = q @ z.t() / temperature                                    # [B anchors, B positives]
    eye = torch.eye(B, dtype=torch.bool, device=logits.device)
    masked = (group[:, None] == group[None, :]) & ~eye
    logits = logits.masked_fill(masked, float("-inf"))
    target = torch.arange(B, device=logits.device)
    loss = F.cross_entropy(logits, target)
    acc = (logits.argmax(1) == target).float().mean()
    chance = (1.0 / (~masked).sum(1).float()).mean()
    return {"loss": loss, "accuracy": acc.detach(), "chance": chance.detach()}


class MomentumEncoder(nn.Module):
    """A copy of ``source`` updated as ``w <- m w + (1 - m) w_source`` by :meth:`update`.

    Its weights are buffers of this module's state (saved with the reward model); the
    source is referenced, not owned (the policy saves it).
    """

    def __init__(self, source: nn.Module, momentum: float = 0.95):
        super().__init__()
        if not 0.0 <= float(momentum) < 1.0:
            from alp.errors import UserError
            raise UserError(f"reward.momentum={momentum}; valid: 0 <= m < 1")
        self.encoder = copy.deepcopy(source)
        for p in self.encoder.parameters():
            p.requires_grad_(False)
        self._source = [source]
        self.momentum = float(momentum)

    @torch.no_grad()
    def update(self) -> None:
        src = self._source[0]
        for pm, p in zip(self.encoder.parameters(), src.parameters()):
            pm.mul_(self.momentum).add_(p.detach(), alpha=1.0 - self.momentum)
        for bm, b in zip(self.encoder.buffers(), src.buffers()):  # BN statistics: the source's own
            bm.copy_(b)

    @torch.no_grad()
    def forward(self, rgb: torch.Tensor) -> torch.Tensor:
        """``[B, H, W, 3]`` uint8 -> features ``[B, D]`` (eval mode, no gradient)."""
        from alp.models.policy import encode_rgb
        self.encoder.eval()
        return encode_rgb(self.encoder, rgb)
