"""Heads on top of backbone features: inverse dynamics (IDM), RND and CRL.

Sizes follow the paper's appendix B: IDM projection 2-layer MLP (D -> 512 -> 512),
prediction MLP ((k+1)*512 -> 512 -> 512 -> 3k); RND predictor/target 2-layer MLPs
(D -> 512 -> 64); CRL projection (D -> 128 -> 128), temperature 0.07.
"""
from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F


def mlp(sizes: list[int]) -> nn.Sequential:
    """Linear layers with ReLU between them (none after the last)."""
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2:
            layers.append(nn.ReLU(inplace=True))
    return nn.Sequential(*layers)


class IDMHead(nn.Module):
    """Predicts the k actions between k+1 consecutive frames: h_proj then g_IDM."""

    def __init__(self, features_dim: int, k: int = 8, num_actions: int = 3,
                 proj_hidden: int = 512, proj_dim: int = 512, pred_hidden: int = 512):
        super().__init__()
        self.k, self.num_actions = k, num_actions
        self.proj = mlp([features_dim, proj_hidden, proj_dim])
        self.pred = mlp([(k + 1) * proj_dim, pred_hidden, pred_hidden, k * num_actions])

    def forward(self, window_feats: torch.Tensor) -> torch.Tensor:
        """``[B, k+1, D]`` backbone features -> action logits ``[B, k, num_actions]``."""
        B = window_feats.shape[0]
        z = self.proj(window_feats)                      # [B, k+1, D] -> [B, k+1, P]
        logits = self.pred(z.reshape(B, -1))             # [B, (k+1)*P] -> [B, k*A]
        return logits.view(B, self.k, self.num_actions)  # chunked by every A units

    def predict(self, window_z: torch.Tensor) -> torch.Tensor:
        """Projected windows ``[B, k+1, P]`` (``proj`` of each frame) -> logits ``[B, k, num_actions]``.

        ``forward`` is ``predict(proj(window_feats))``; the IDM loss instead projects each
        frame once and gathers its windows from the projections, since a frame sits in up to
        k+1 windows (the same values; 9x fewer projection rows at k = 8)."""
        B = window_z.shape[0]
        return self.pred(window_z.reshape(B, -1)).view(B, self.k, self.num_actions)

    def loss(self, window_feats: torch.Tensor | None, actions: torch.Tensor,
             window_z: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        """Cross-entropy averaged over the k steps; ``actions`` ``[B, k]`` int64. Pass either
        ``window_feats`` ``[B, k+1, D]`` or their projections ``window_z`` ``[B, k+1, P]``."""
        logits = self(window_feats) if window_z is None else self.predict(window_z)
        loss = F.cross_entropy(logits.reshape(-1, self.num_actions), actions.reshape(-1))
        acc = (logits.argmax(-1) == actions).float().mean()
        return {"loss": loss, "accuracy": acc.detach()}


class RNDHead(nn.Module):
    """Random network distillation on features: frozen random target, trained predictor."""

    def __init__(self, features_dim: int, hidden: int = 512, out_dim: int = 64):
        super().__init__()
        self.predictor = mlp([features_dim, hidden, out_dim])
        self.target = mlp([features_dim, hidden, out_dim])
        for p in self.target.parameters():
            p.requires_grad_(False)

    def error(self, feats: torch.Tensor) -> torch.Tensor:
        """``[B, D]`` -> squared prediction error ``[B]`` (mean over the output dims)."""
        with torch.no_grad():
            target = self.target(feats)
        return (self.predictor(feats) - target).pow(2).mean(dim=1)


def augment(rgb: torch.Tensor, generator: torch.Generator | None = None,
            scale: tuple[float, float] = (0.08, 1.0), ratio: tuple[float, float] = (3 / 4, 4 / 3),
            saturation: float = 0.8, flip_p: float = 0.5, jitter: float = 0.0, jitter_p: float = 0.8,
            greyscale_p: float = 0.0) -> torch.Tensor:
    """SimCLR-style views: random resized crop, horizontal flip, colour jitter.

    ``rgb`` ``[B, 3, H, W]`` float in [0, 1] -> same shape; one draw per image.
    Defaults follow torchvision's RandomResizedCrop and jitter saturation only, by a factor in
    [1 - ``saturation``, 1 + ``saturation``]. ``jitter`` > 0 replaces that with SimCLR's colour
    jitter of strength ``jitter`` (brightness, contrast and saturation by 0.8 s, hue by 0.2 s,
    each image with probability ``jitter_p``), then greyscale with probability ``greyscale_p``:
    the original CRL uses strength 1.2 and greyscale 0.2.

    Written here rather than with torchvision.transforms.v2 because those draw one set of
    parameters per call, and the views need one draw per image of a batch, on one generator.
    The colour steps work in place on the crop's output, in the same order of operations as
    the plain formulas (bit-identical; ``tests/test_crl_reward.py`` keeps those as the
    reference): a frame's views were 85 % of CRL's reward time, one full-size temporary per
    operation, and in place they cost about half (docs/benchmarks.md).
    """
    B, _, H, W = rgb.shape
    dev = rgb.device
    u = lambda *s: torch.rand(*s, generator=generator).to(dev)  # noqa: E731
    area = scale[0] + (scale[1] - scale[0]) * u(B)
    log_r = torch.log(torch.tensor(ratio))
    r = torch.exp(log_r[0] + (log_r[1] - log_r[0]) * u(B))
    w = torch.sqrt(area * r).clamp(max=1.0)  # crop size as a share of the image side
    h = torch.sqrt(area / r).clamp(max=1.0)
    cx = (1 - w) * (2 * u(B) - 1)  # centre in [-1+w, 1-w] (normalised coordinates)
    cy = (1 - h) * (2 * u(B) - 1)
    flip = torch.where(u(B) < flip_p, -1.0, 1.0)
    grid = crop_grid(w * flip, cx, h, cy, H, W)
    out = F.grid_sample(rgb, grid, mode="bilinear", padding_mode="reflection", align_corners=False)
    if jitter > 0:
        return _colour_jitter(out, u, jitter, jitter_p, greyscale_p)
    # saturation: blend with the grey image by a factor in [1-s, 1+s]
    f = (1 - saturation + 2 * saturation * u(B)).view(B, 1, 1, 1)
    g = _grey(out)
    return out.sub_(g).mul_(f).add_(g).clamp_(0, 1)  # g + f (x - g), in place


def crop_grid(sx: torch.Tensor, tx: torch.Tensor, sy: torch.Tensor, ty: torch.Tensor, H: int, W: int) -> torch.Tensor:
    """``F.affine_grid`` (``align_corners=False``) of the axis-aligned maps x' = sx x + tx,
    y' = sy y + ty (``[B]`` each): the sampling grid ``[B, H, W, 2]`` of a crop, bit for bit.

    Why not ``F.affine_grid``: it multiplies an ``[H*W, 3]`` base grid by each ``[3, 2]``
    matrix with ``bmm``, and a product with an inner size of 3 was 40 % of a view's time on a CPU.
    The matrix's off-diagonal terms are zeros here, so each coordinate is one product and one
    sum, rounded as ``bmm`` rounds them (``tests/test_crl_reward.py`` checks the equality)."""
    B = sx.shape[0]
    # affine_grid's base coordinates: linspace(-1, 1) * (n - 1) / n, in that order of rounding
    xs = torch.linspace(-1, 1, W, device=sx.device) * (W - 1) / W
    ys = torch.linspace(-1, 1, H, device=sx.device) * (H - 1) / H
    grid = torch.empty(B, H, W, 2, device=sx.device)
    grid[..., 0] = xs.view(1, 1, W) * sx.view(B, 1, 1) + tx.view(B, 1, 1)
    grid[..., 1] = ys.view(1, H, 1) * sy.view(B, 1, 1) + ty.view(B, 1, 1)
    return grid


def _grey(x: torch.Tensor) -> torch.Tensor:
    """ITU-R 601 luma of ``[B, 3, H, W]`` -> ``[B, 1, H, W]``."""
    return (0.299 * x[:, 0] + 0.587 * x[:, 1] + 0.114 * x[:, 2]).unsqueeze(1)


def _colour_jitter(x: torch.Tensor, u, s: float, p: float, greyscale_p: float) -> torch.Tensor:
    """SimCLR's colour distortion of strength ``s`` with per-image factors, in a fixed order
    (brightness, contrast, saturation, hue; torchvision's ColorJitter shuffles it). The hue
    shift rotates the chroma plane of YIQ, a linear stand-in for HSV's hue that keeps it batched.
    Overwrites ``x`` (``augment``'s own crop output)."""
    B = x.shape[0]
    on = (u(B) < p).float().view(B, 1, 1, 1)
    factor = lambda k: 1 + on * k * (2 * u(B) - 1).view(B, 1, 1, 1)  # noqa: E731  identity where off
    x = x.mul_(factor(0.8 * s)).clamp_(0, 1)                       # brightness
    mean = _grey(x).mean(dim=(2, 3), keepdim=True)
    x = x.sub_(mean).mul_(factor(0.8 * s)).add_(mean).clamp_(0, 1)  # contrast: mean + f (x - mean)
    g = _grey(x)
    x = x.sub_(g).mul_(factor(0.8 * s)).add_(g).clamp_(0, 1)        # saturation: g + f (x - g)
    angle = 2 * torch.pi * min(0.2 * s, 0.5) * (2 * u(B) - 1) * on.view(B)
    to_yiq = x.new_tensor([[0.299, 0.587, 0.114], [0.596, -0.274, -0.322], [0.211, -0.523, 0.312]])
    cos, sin = torch.cos(angle), torch.sin(angle)
    rot = torch.zeros(B, 3, 3, device=x.device)
    rot[:, 0, 0] = 1
    rot[:, 1, 1], rot[:, 1, 2], rot[:, 2, 1], rot[:, 2, 2] = cos, -sin, sin, cos
    m = torch.linalg.inv(to_yiq) @ rot @ to_yiq                    # [B, 3, 3], RGB -> RGB
    x = torch.einsum("bij,bjhw->bihw", m, x).clamp_(0, 1)
    grey = (u(B) < greyscale_p).nonzero().flatten()
    # = grey * luma + (1 - grey) * x exactly, for grey in {0, 1}; the luma of only those images,
    # written in place (a full-batch torch.where was 15 % of a view's time)
    x[grey] = _grey(x[grey]).expand(-1, 3, -1, -1)
    return x


class CRLHead(nn.Module):
    """SimCLR projection for CRL: InfoNCE loss and reward 1 - sim(view1, view2)."""

    def __init__(self, features_dim: int, hidden: int = 128, out_dim: int = 128, temperature: float = 0.07):
        super().__init__()
        self.proj = mlp([features_dim, hidden, out_dim])
        self.temperature = temperature

    def embed(self, feats: torch.Tensor) -> torch.Tensor:
        return F.normalize(self.proj(feats), dim=1)  # [B, D] -> [B, out] on the unit sphere

    def similarity(self, f1: torch.Tensor, f2: torch.Tensor) -> torch.Tensor:
        """Dot-product similarity of the normalised embeddings of two views ``[B]``."""
        return (self.embed(f1) * self.embed(f2)).sum(dim=1)

    def loss(self, f1: torch.Tensor, f2: torch.Tensor) -> dict[str, torch.Tensor]:
        """Symmetric InfoNCE (NT-Xent) over 2B views; positives are the two views of one frame."""
        z = torch.cat([self.embed(f1), self.embed(f2)])  # [2B, out]
        B = f1.shape[0]
        logits = z @ z.t() / self.temperature             # [2B, 2B]
        logits.fill_diagonal_(float("-inf"))
        target = torch.cat([torch.arange(B, 2 * B), torch.arange(0, B)]).to(z.device)
        loss = F.cross_entropy(logits, target)
        acc = (logits.argmax(1) == target).float().mean()
        return {"loss": loss, "accuracy": acc.detach()}
