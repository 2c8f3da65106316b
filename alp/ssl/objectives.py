"""Contrastive objectives on recorded frames: SimCLR and CPC (paper section 4, appendix B).

Both wrap the pretraining backbone ``M_repr`` (``alp.models.backbone``) with small heads:

* SimCLR: two views of a frame by CRL's augmentations (``alp.models.heads.augment``), a
  2-layer projection (D -> 256 -> 128) and NT-Xent at temperature 0.07 over the 2B views
  (``CRLHead.loss``: the same loss CRL uses, so the two baselines share one implementation).
* CPC: a frame and a frame up to 4 steps later in the same episode are a positive pair;
  the anchor's projection z = h(M_repr(o_t)) (D -> 256 -> 128) goes through a forward
  prediction MLP (128 -> 256 -> 128) and is scored against every positive of the batch by
  dot product; candidates from the anchor's own env (other than its positive) are masked,
  so the negatives come from the other environments, as in the paper's appendix C.

``sample`` draws a batch of frame indices (numpy, from a split); ``loss`` returns
``{"loss", "accuracy", "chance"}`` where chance is the accuracy of a uniform guess among
each anchor's candidates.
"""
from __future__ import annotations

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from alp.models.heads import CRLHead, augment, mlp
from alp.models.policy import encode_float, encode_rgb, has_input_stage
from alp.rl.contrastive import masked_info_nce
from alp.rl.rewards import to_chw_float
from alp.ssl.frames import RecordedFrames


class SimCLR(nn.Module):
    def __init__(self, backbone: nn.Module, proj_hidden: int = 256, proj_dim: int = 128, temperature: float = 0.07):
        super().__init__()
        self.backbone = backbone
        self.head = CRLHead(backbone.features_dim, proj_hidden, proj_dim, temperature)

    def sample(self, data: RecordedFrames, pool: np.ndarray, batch_size: int, rng: np.random.Generator) -> dict:
        idx = np.sort(rng.choice(pool, batch_size, replace=len(pool) < batch_size))
        return {"rgb": torch.from_numpy(data.rgb[idx])}

    def loss(self, batch: dict, generator: torch.Generator | None = None) -> dict[str, torch.Tensor]:
        x = to_chw_float(batch["rgb"])                          # [B, H, W, 3] -> [B, 3, H, W]
        B = x.shape[0]
        views = torch.cat([augment(x, generator), augment(x, generator)])
        # one pass, so BN's statistics span both views; encode_float pools before normalising and
        # runs channels-last, as CRL's encoder does (the same function, faster on a CPU)
        f = encode_float(self.backbone, views)
        out = self.head.loss(f[:B], f[B:])
        out["chance"] = torch.tensor(1.0 / (2 * B - 1))
        return out


class CPC(nn.Module):
    NEGATIVES = ("other_envs", "other_episodes")

    def __init__(self, backbone: nn.Module, proj_hidden: int = 256, proj_dim: int = 128, pred_hidden: int = 256,
                 max_offset: int = 4, temperature: float = 1.0, normalize: bool = False,
                 negatives: str = "other_envs"):
        super().__init__()
        if negatives not in self.NEGATIVES:
            from alp.errors import UserError
            raise UserError(f"ssl.negatives={negatives!r}; valid: {', '.join(self.NEGATIVES)}")
        self.backbone = backbone
        self.proj = mlp([backbone.features_dim, proj_hidden, proj_dim])
        self.pred = mlp([proj_dim, pred_hidden, proj_dim])
        self.max_offset, self.temperature, self.normalize = int(max_offset), float(temperature), bool(normalize)
        self.negatives = negatives

    def sample(self, data: RecordedFrames, pool: np.ndarray, batch_size: int, rng: np.random.Generator) -> dict:
        nxt = data.successors(self.max_offset)                  # [M, K], -1: none
        pool = pool[(nxt[pool] >= 0).any(1)]
        if len(pool) == 0:
            from alp.errors import UserError
            raise UserError("no frame of this split has a successor in its episode; record longer episodes")
        idx = np.sort(rng.choice(pool, batch_size, replace=len(pool) < batch_size))
        valid = nxt[idx] >= 0
        k = (rng.random(valid.shape) * valid).argmax(1)         # a uniform valid offset per anchor
        pos = nxt[idx, k]
        group = data.env if self.negatives == "other_envs" else data.episode
        return {"anchor": torch.from_numpy(data.rgb[idx]), "positive": torch.from_numpy(data.rgb[pos]),
                "group": torch.from_numpy(group[idx]), "offset": torch.from_numpy(k + 1)}

    def loss(self, batch: dict, generator: torch.Generator | None = None) -> dict[str, torch.Tensor]:
        frames = torch.cat([batch["anchor"], batch["positive"]])  # [2B, H, W, 3] uint8
        B = frames.shape[0] // 2
        # the policy's path for uint8 frames (pooled before the float work; see SimCLR.loss)
        f = encode_rgb(self.backbone, frames) if has_input_stage(self.backbone) else self.backbone(to_chw_float(frames))
        z = self.proj(f)                                        # [2B, P]
        q, zp = self.pred(z[:B]), z[B:]                          # prediction of the future frame's z
        return masked_info_nce(q, zp, batch["group"].to(z.device), self.temperature, self.normalize)
