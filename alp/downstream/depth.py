"""Depth estimation: an encoder-decoder whose encoder is ``M_repr``; output in metres.

- ResNet encoder (``alp.models.backbone.Backbone``) -> FPN-style top-down decoder with
  lateral connections to stride 4, two conv/upsample steps to full resolution.
- ViT-B/16 encoder (``ViTBackbone.forward_tokens``) -> transformer decoder (the paper:
  8 heads, 6 layers): one learned query per patch cross-attends to the encoder tokens
  and is read out as that patch's 16x16 depth values.

Both end in a softplus, so depth is positive; the last bias starts at the training
set's mean depth. Losses use valid pixels only (ground truth > 0).
"""
from __future__ import annotations

import math
import time

import torch
import torch.nn as nn
import torch.nn.functional as F
from torch.utils.data import DataLoader, Dataset

from alp.config import typed
from alp.config_schema import Depth
from alp.data.transforms import collate, random_hflip
from alp.downstream.weights import init_state_dict
from alp.models.load import load_body_state_dict
from alp.errors import UserError
from alp.eval.depth_metrics import DepthAccumulator, valid_mask
from alp.models.backbone import Backbone, ViTBackbone

LOSSES = ("l1", "l2", "silog")


def _inv_softplus(y: float) -> float:
    return y + math.log(-math.expm1(-y))


def _conv_gn_relu(cin: int, cout: int) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, 3, padding=1, bias=False), nn.GroupNorm(min(8, cout // 4) or 1, cout),
                         nn.ReLU(inplace=True))


class ResNetDepth(nn.Module):
    """``[B, 3, H, W]`` RGB in [0, 1] -> depth ``[B, H, W]`` metres."""

    def __init__(self, arch: str = "resnet50", width: float = 1.0, norm: str = "bn", input_pool: bool = False,
                 decoder_channels: int = 128, init_depth: float = 3.0, channels_last: bool = True):
        super().__init__()
        # Channels-last activations, and weights (depth_model_from_config): oneDNN's convolutions run
        # natively in that layout, and the decoder's 3x3 convolutions at stride 4 are most of a step.
        # The same function up to float rounding, 1.1-1.2x faster per cpu-scale training step
        # (docs/benchmarks.md, "Depth in channels-last").
        self.channels_last = bool(channels_last)
        self.backbone = Backbone(arch, width, norm, input_pool)
        c = decoder_channels
        self.lateral = nn.ModuleList(nn.Conv2d(ch, c, 1) for ch in self.backbone.stage_channels)
        self.fuse = nn.ModuleList(_conv_gn_relu(c, c) for _ in self.backbone.stage_channels)
        self.head = nn.Sequential(_conv_gn_relu(c, c // 2), nn.Upsample(scale_factor=2, mode="bilinear"),
                                  _conv_gn_relu(c // 2, c // 2), nn.Conv2d(c // 2, 1, 3, padding=1))
        nn.init.constant_(self.head[-1].bias, _inv_softplus(init_depth))
        self.register_buffer("train_mean_depth", torch.tensor(float(init_depth)))

    @property
    def encoder_body(self) -> nn.Module:
        return self.backbone.body

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.channels_last:
            x = x.contiguous(memory_format=torch.channels_last)
        maps = self.backbone.forward_maps(x)  # 4 maps at strides 4..32 (x2 with input_pool)
        p = self.fuse[-1](self.lateral[-1](maps[-1]))
        for i in range(len(maps) - 2, -1, -1):  # top-down: upsample, add the lateral, fuse
            p = F.interpolate(p, size=maps[i].shape[-2:], mode="bilinear", align_corners=False)
            p = self.fuse[i](p + self.lateral[i](maps[i]))
        out = self.head(p)  # [B, 1, H/2, W/2] (stride-4 map upsampled once)
        out = F.interpolate(out, size=x.shape[-2:], mode="bilinear", align_corners=False)
        return F.softplus(out[:, 0])  # [B, H, W]


class ViTDepth(nn.Module):
    """ViT-B/16 encoder + transformer decoder; ``[B, 3, H, W]`` -> ``[B, H, W]`` metres."""

    def __init__(self, arch: str = "vit_b_16", image_size: int = 224, decoder_dim: int = 512, heads: int = 8,
                 layers: int = 6, init_depth: float = 3.0):
        super().__init__()
        self.encoder = ViTBackbone(arch, image_size=image_size)
        self.patch = self.encoder.vit.patch_size
        self.grid = image_size // self.patch
        self.proj = nn.Linear(self.encoder.features_dim, decoder_dim)
        self.queries = nn.Parameter(torch.randn(self.grid * self.grid, decoder_dim) * 0.02)
        layer = nn.TransformerDecoderLayer(decoder_dim, heads, dim_feedforward=4 * decoder_dim, dropout=0.0,
                                           batch_first=True, norm_first=True)
        self.decoder = nn.TransformerDecoder(layer, layers, norm=nn.LayerNorm(decoder_dim))
        self.readout = nn.Linear(decoder_dim, self.patch * self.patch)
        nn.init.zeros_(self.readout.weight)
        nn.init.constant_(self.readout.bias, _inv_softplus(init_depth))
        self.register_buffer("train_mean_depth", torch.tensor(float(init_depth)))

    @property
    def encoder_body(self) -> nn.Module:
        return self.encoder.vit

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b = x.shape[0]
        memory = self.proj(self.encoder.forward_tokens(x))  # [B, 1+N, D]
        h = self.decoder(self.queries.expand(b, -1, -1), memory)  # [B, N, D]
        p, g = self.patch, self.grid
        out = self.readout(h).view(b, g, g, p, p).permute(0, 1, 3, 2, 4).reshape(b, 1, g * p, g * p)
        out = F.interpolate(out, size=x.shape[-2:], mode="bilinear", align_corners=False)
        return F.softplus(out[:, 0])


def depth_model_from_config(cfg: Depth | dict, load_init: bool = True, init_depth: float | None = None) -> nn.Module:
    """Build from a ``depth`` config (typed; a dict, e.g. a model file's, is checked into one);
    with ``load_init`` load ``cfg.init`` into the encoder. ``init_depth`` (metres, e.g. the
    training slice's mean) overrides ``model.init_depth``."""
    cfg = typed(cfg)
    m = cfg.model
    init_depth = float(init_depth if init_depth is not None else m.init_depth)  # float(): a numpy mean too
    if m.arch.startswith("vit"):
        model = ViTDepth(m.arch, m.vit_image_size, m.vit_decoder_dim, m.vit_decoder_heads, m.vit_decoder_layers,
                         init_depth)
    else:
        try:
            model = ResNetDepth(m.arch, m.width, m.norm, m.input_pool, m.decoder_channels, init_depth,
                                m.channels_last)
        except ValueError as e:
            raise UserError(str(e)) from None
    if load_init:
        sd = init_state_dict(cfg.init, m.arch, m.width, cfg.init_file)
        if sd is not None:
            load_body_state_dict(model.encoder_body, sd, what=f"init {cfg.init}")
    if isinstance(model, ResNetDepth) and model.channels_last:
        model = model.to(memory_format=torch.channels_last)  # see ResNetDepth.__init__
    return model


# ----------------------------------------------------------------------------- data and loss


def resize_batch(images, depths, size: tuple[int, int] | None):
    """Lists of ``[3, H, W]`` and ``[H, W]`` -> stacked ``[B, 3, h, w]``, ``[B, h, w]`` at ``size``.

    Depth is resized by nearest neighbour so invalid (0) pixels stay invalid. With ``size``
    None all images must already share one size.
    """
    if size is None:
        sizes = {tuple(im.shape[-2:]) for im in images}
        if len(sizes) > 1:
            raise UserError(f"images of different sizes {sorted(sizes)} in one batch; set image_size=[H,W]")
        return torch.stack(list(images)), (torch.stack(list(depths)) if depths is not None else None)
    size = tuple(int(s) for s in size)
    out_i = torch.stack([im if tuple(im.shape[-2:]) == size else
                         F.interpolate(im[None], size=size, mode="bilinear", align_corners=False)[0] for im in images])
    if depths is None:
        return out_i, None
    out_d = torch.stack([d if tuple(d.shape[-2:]) == size else
                         F.interpolate(d[None, None], size=size, mode="nearest")[0, 0] for d in depths])
    return out_i, out_d


def depth_loss(pred: torch.Tensor, target: torch.Tensor, kind: str = "l1", silog_lambda: float = 0.85) -> torch.Tensor:
    """Loss over valid pixels (target > 0): ``l1``, ``l2``, or ``silog`` (scale-aware log loss:
    ``sqrt(mean(d^2) - lambda mean(d)^2)``, d = log pred - log target; lambda < 1 keeps scale)."""
    v = valid_mask(target)
    if not bool(v.any()):
        return pred.sum() * 0.0
    p, t = pred[v].float(), target[v].float()
    if kind == "l1":
        return (p - t).abs().mean()
    if kind == "l2":
        return ((p - t) ** 2).mean()
    if kind == "silog":
        d = torch.log(p.clamp_min(1e-3)) - torch.log(t)
        return torch.sqrt(((d ** 2).mean() - silog_lambda * d.mean() ** 2).clamp_min(1e-8))
    raise UserError(f"unknown depth loss {kind!r}; valid: {', '.join(LOSSES)}")


def depth_train_loss(model: nn.Module, batch, device: torch.device, *, image_size, kind: str = "l1",
                     flip_prob: float = 0.5) -> dict:
    images, targets = batch
    pairs = [random_hflip(im, t, flip_prob) for im, t in zip(images, targets)]
    x, d = resize_batch([p[0] for p in pairs], [p[1]["depth"] for p in pairs], image_size)
    x, d = x.to(device), d.to(device)
    pred = model(x)
    return {"loss": depth_loss(pred, d, kind), "n_images": len(pairs)}


def mean_depth(dataset: Dataset, max_images: int = 200) -> float:
    """Mean valid depth (metres) over up to ``max_images`` images spread over ``dataset``."""
    n = len(dataset)
    idx = sorted({int(i * n / min(n, max_images)) for i in range(min(n, max_images))})
    total, count = 0.0, 0
    for i in idx:
        d = dataset[i][1]["depth"]
        v = valid_mask(d)
        total += float(d[v].double().sum())
        count += int(v.sum())
    if count == 0:
        raise UserError("the depth training data has no valid depth pixel (all depth is 0)")
    return total / count


# ----------------------------------------------------------------------------- evaluation


@torch.inference_mode()
def predict_depth(model: nn.Module, images: list[torch.Tensor], device: torch.device, image_size=None
                  ) -> list[torch.Tensor]:
    """Images ``[3, H, W]`` -> depth ``[H, W]`` metres at each input's own size (CPU)."""
    model.eval()
    x, _ = resize_batch(images, None, image_size)
    pred = model(x.to(device))[:, None]  # [B, 1, h, w]
    return [F.interpolate(p[None], size=im.shape[-2:], mode="bilinear", align_corners=False)[0, 0].float().cpu()
            for p, im in zip(pred, images)]


@torch.inference_mode()
def evaluate_depth(model: nn.Module, dataset: Dataset, device: torch.device, *, image_size=None, batch_size: int = 8,
                   workers: int = 0, progress: bool = False) -> dict:
    """RMSE (metres, valid pixels) of ``model`` on every image of ``dataset``, and the RMSE of
    predicting the training mean depth everywhere (``rmse_mean_baseline``)."""
    from tqdm import tqdm

    if len(dataset) == 0:
        raise UserError("the evaluation dataset has no images")
    t0 = time.perf_counter()
    loader = DataLoader(dataset, batch_size=batch_size, shuffle=False, num_workers=workers, collate_fn=collate)
    acc, base = DepthAccumulator(), DepthAccumulator()
    mean = float(getattr(model, "train_mean_depth", torch.tensor(float("nan"))))
    for images, targets in tqdm(loader, disable=not progress, desc="evaluate", dynamic_ncols=True):
        for pred, t in zip(predict_depth(model, list(images), device, image_size), targets):
            acc.update(pred, t["depth"])
            base.update(torch.full_like(t["depth"], mean), t["depth"])
    res = acc.result()
    if res["n_images"] != len(dataset):
        raise RuntimeError(f"evaluated {res['n_images']} images but the dataset has {len(dataset)}: "
                           "refusing to report metrics on a partial set")
    seconds = time.perf_counter() - t0
    return {**res, "rmse_mean_baseline": base.result()["rmse"], "train_mean_depth": mean, "seconds": seconds,
            "seconds_per_1000_images": 1000 * seconds / res["n_images"]}


# ----------------------------------------------------------------------------- training


def finetune_depth(cfg: Depth | dict, run_dir, dataset: Dataset, *, resume: bool = False,
                   progress: bool = True) -> dict:
    """Train the depth model on ``dataset`` as ``cfg`` (a resolved ``depth`` config) says; files in ``run_dir``.

    ``model.pt`` is the checkpoint with the lowest RMSE on a slice held out of ``dataset``.
    """
    from alp.downstream.device import resolve_device
    from alp.downstream.loader import split_train_val
    from alp.downstream.loop import fit, fit_options
    from alp.downstream.schedule import build_scheduler

    cfg = typed(cfg)
    tc = cfg.train
    device = resolve_device(cfg.device)
    torch.manual_seed(tc.seed)
    train, val = split_train_val(dataset, tc.val_fraction, tc.seed, tc.val_max_images)
    max_steps = tc.max_steps  # null: train.epochs passes over the training slice
    if max_steps is None:
        max_steps = tc.epochs * max(1, len(train) // tc.batch_size)
    model = depth_model_from_config(cfg, load_init=not resume, init_depth=None if resume else mean_depth(train))
    optimizer = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=tc.lr,
                                  weight_decay=tc.weight_decay)
    scheduler = build_scheduler(optimizer, tc, max_steps)
    size = cfg.image_size
    ec = cfg.eval

    def validate(m):
        res = evaluate_depth(m, val, device, image_size=size, batch_size=ec.batch_size)
        return {**res, "neg_rmse": -res["rmse"]}  # fit keeps the highest score

    kind, flip = tc.loss, tc.hflip
    return fit(model, optimizer, scheduler,
               lambda m, b: depth_train_loss(m, b, device, image_size=size, kind=kind, flip_prob=flip),
               run_dir=run_dir, config=cfg.to_dict(), device=device, validate_fn=validate if val is not None else None,
               score_key="neg_rmse", resume=resume, progress=progress, task="depth",
               **fit_options(tc, train, collate, max_steps))
