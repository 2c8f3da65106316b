"""Intrinsic rewards (RND, CRL, their momentum variants), the reward normaliser, the reward
trainer, and the table that builds a reward model from its ``reward.type``.

A reward model either owns a backbone (``reward.encoder=own``: the ``rnd``/``crl``
baselines and ``crl_alp``, a separate network trained only by the reward loss), reads the
policy backbone's detached features (``policy``: ``rnd_alp``, the reward loss trains only its
heads, so ``M_repr`` gets gradient from PPO and IDM alone), trains the shared backbone too
(``shared``: ``crl_alp_original``, whose InfoNCE then also trains ``M_repr``; its reward came
to pay for one action and the policy collapsed, docs/baselines.md), or reads a momentum copy
of it (``momentum``: ``crl_alp_simclr``). Rewards
are the novelty of the frame an action leads to, r_t = r(o_{t+1}).

Adding a reward is one class and one entry in ``REWARDS``: decorate the class with
``@register_reward("name")`` and give it ``from_config(cfg, features_dim, make_backbone,
policy_backbone, generator)`` (``cfg``: the typed ``reward:`` section, read by attribute) and the interface of
``RNDReward``: ``rewards(rgb, feats) -> (rewards [B], cache)`` without gradient, ``loss(rgb,
feats, cache) -> {"loss": ..., ...}`` for ``RewardTrainer``, optionally ``after_update()``
and ``shared_parameters()``. ``reward.type=name`` then selects it (docs/architecture.md).
"""
from __future__ import annotations

import contextlib

import torch
import torch.nn as nn

from alp.config import add_reward_type
from alp.config_schema import Reward
from alp.errors import UserError
from alp.models.heads import CRLHead, RNDHead, augment
from alp.models.policy import encode_float, encode_rgb
from alp.rl.contrastive import MomentumEncoder

# reward.type -> the class that builds that reward model (``register_reward``); "none": no model
REWARDS: dict[str, type] = {}
MOMENTUM = 0.95  # reward.momentum's default (encoder=momentum)


def register_reward(name: str):
    """Class decorator: ``reward.type=name`` builds the reward model with ``cls.from_config``
    (the config's schema accepts the name from then on)."""
    def add(cls):
        REWARDS[name] = cls
        add_reward_type(name)
        return cls
    return add


@contextlib.contextmanager
def frozen_norm_stats(module: nn.Module):
    """Inside: BatchNorm layers of ``module`` normalise with batch statistics (train mode) but
    leave their running statistics as they are (momentum 0), so that frames which the policy
    never acts on (CRL's augmented views) do not move the statistics it acts with."""
    bns = [m for m in module.modules() if isinstance(m, nn.modules.batchnorm._BatchNorm)]
    saved = [m.momentum for m in bns]
    for m in bns:
        m.momentum = 0.0
    try:
        yield
    finally:
        for m, mom in zip(bns, saved):
            m.momentum = mom


def to_chw_float(rgb: torch.Tensor) -> torch.Tensor:
    """``[B, H, W, 3]`` uint8 -> ``[B, 3, H, W]`` float in [0, 1]."""
    return rgb.permute(0, 3, 1, 2).float().div(255.0)


class RunningMeanStd:
    """Running mean and variance of a stream of batches (parallel-variance formula)."""

    def __init__(self):
        self.mean, self.var, self.count = 0.0, 1.0, 1e-4

    def update(self, x: torch.Tensor) -> None:
        x = x.double().flatten()
        b_mean, b_var, b_count = x.mean().item(), x.var(unbiased=False).item(), x.numel()
        delta, tot = b_mean - self.mean, self.count + b_count
        m2 = self.var * self.count + b_var * b_count + delta ** 2 * self.count * b_count / tot
        self.mean, self.var, self.count = self.mean + delta * b_count / tot, m2 / tot, tot

    def state_dict(self) -> dict:
        return {"mean": self.mean, "var": self.var, "count": self.count}

    def load_state_dict(self, d: dict) -> None:
        self.mean, self.var, self.count = d["mean"], d["var"], d["count"]


class RewardNormalizer:
    """Divide rewards by a running standard deviation (``centered``: after subtracting the rollout mean).

    ``mode="returns"``: of the discounted sum of past rewards (RND, Burda et al.; CleanRL).
    ``mode="rewards"``: of the past rewards themselves (the paper's wording, appendix A).
    ``mode="centered"``: ``(r - m) / s`` with m the rollout's mean reward and s the running
    std of the centred rewards (CRL).
    With returns, the running variance keeps the early ramp of the discounted sum, so as
    the novelty falls the normalised rewards shrink towards the entropy bonus's scale
    (seen at cpu scale: 0.024 -> 0.002 per step while entropy stayed at ln 3).

    Why CRL needs ``centered``: its reward 1 - sim(view 1, view 2) is positive on every frame
    with a spread about half its mean, so divided by its std it is ~2 per step on every
    frame (RND's error: 0.1-0.5). Advantages are not normalised (DD-PPO) and the clipped
    value loss lets V rise only ~1 per update towards the ~200 this offset is worth, so for
    the whole cpu-scale run every action's advantage is ~+23 +- 10 while the actions differ by
    < 1 (measured, docs/stage1.md): the policy-gradient noise is ~100x the entropy bonus
    and the policy collapses to one action (turning on the spot). Episodes have a fixed
    length (no deaths), so subtracting a constant leaves the best policy unchanged. The
    rollout's own mean, not a running one: the reward rises several-fold while the encoder
    learns the augmentations, and a running mean lags that rise (at smoke scale it left
    +0.3..+1.0 per step).
    """

    MODES = ("returns", "rewards", "centered")

    def __init__(self, num_envs: int, gamma: float = 0.99, mode: str = "returns"):
        if mode not in self.MODES:
            raise UserError(f"ppo.normalize_rewards={mode!r}; valid: {', '.join(self.MODES)}, false")
        self.gamma, self.mode = gamma, mode
        self.discounted = torch.zeros(num_envs, dtype=torch.float64)
        self.rms = RunningMeanStd()

    def __call__(self, rewards: torch.Tensor) -> torch.Tensor:
        """``[T, N]`` raw rewards -> normalised ``[T, N]`` (the filter runs across episodes)."""
        if self.mode == "centered":
            rewards = rewards - rewards.mean()
        if self.mode in ("rewards", "centered"):
            self.rms.update(rewards.double())
        else:
            rets = []
            for r in rewards.double():
                self.discounted = self.discounted * self.gamma + r
                rets.append(self.discounted.clone())
            self.rms.update(torch.stack(rets))
        return self.scale(rewards)

    def scale(self, rewards: torch.Tensor) -> torch.Tensor:
        """``rewards`` divided by the running std as it stands, without updating it (the reward
        wrappers, ``alp.rl.wrappers``, scale each step's reward between two updates)."""
        return (rewards / (self.rms.var ** 0.5 + 1e-8)).to(rewards.dtype)

    def state_dict(self) -> dict:
        return {"discounted": self.discounted.clone(), "rms": self.rms.state_dict()}

    def load_state_dict(self, d: dict) -> None:
        self.discounted = d["discounted"].clone()
        self.rms.load_state_dict(d["rms"])


@register_reward("rnd")
class RNDReward(nn.Module):
    """RND novelty ||g(f(o)) - g_bar(f_bar(o))||^2; with ``encoder``, f is trained and f_bar frozen."""

    def __init__(self, features_dim: int, hidden: int = 512, out_dim: int = 64,
                 encoder: nn.Module | None = None, target_encoder: nn.Module | None = None):
        super().__init__()
        self.head = RNDHead(features_dim, hidden, out_dim)
        self.encoder = encoder
        self.target_encoder = target_encoder
        if target_encoder is not None:
            for p in target_encoder.parameters():
                p.requires_grad_(False)

    def error(self, rgb: torch.Tensor | None, shared_feats: torch.Tensor | None) -> torch.Tensor:
        """rgb ``[B, H, W, 3]`` uint8 or the shared features ``[B, D]`` -> error ``[B]``."""
        if self.encoder is None:
            return self.head.error(shared_feats.detach())
        with torch.no_grad():
            self.target_encoder.eval()
            target = self.head.target(encode_rgb(self.target_encoder, rgb))
        return (self.head.predictor(encode_rgb(self.encoder, rgb)) - target).pow(2).mean(dim=1)

    @torch.no_grad()
    def rewards(self, rgb, shared_feats) -> tuple[torch.Tensor, dict]:
        if self.encoder is not None:
            self.encoder.eval()
        return self.error(rgb, shared_feats), {}

    def loss(self, rgb, shared_feats, cache: dict | None = None) -> dict[str, torch.Tensor]:
        if self.encoder is not None:
            self.encoder.train()
        err = self.error(rgb, shared_feats).mean()
        return {"loss": err, "error": err.detach()}


    @classmethod
    def from_config(cls, cfg: Reward, features_dim: int, make_backbone, policy_backbone: nn.Module | None,
                    generator: torch.Generator | None = None) -> nn.Module:
        """``reward.type=rnd``: on an own backbone (trained, with a frozen random target backbone),
        on the policy's detached features, or on a momentum copy of the policy backbone."""
        if cfg.encoder == "momentum":  # contrastive ALP (appendix C): the reward reads a momentum copy
            # reward.momentum is optional (only encoder=momentum reads it): unset is MOMENTUM
            return MomentumRNDReward(features_dim, cfg.rnd_hidden, cfg.rnd_out, policy_backbone,
                                     cfg.get("momentum", MOMENTUM))
        # encoder=shared is refused by the schema for rnd (the RND error on a trained backbone can be
        # driven to 0 by making its features constant)
        own = cfg.encoder == "own"
        enc = make_backbone() if own else None
        target = make_backbone() if own else None
        return cls(features_dim, cfg.rnd_hidden, cfg.rnd_out, enc, target)


def view_arguments(views: dict | None) -> dict:
    """``reward.views`` (absent: ``augment``'s defaults) -> keyword arguments of ``augment``."""
    names = {"crop_scale": "scale", "saturation": "saturation", "jitter": "jitter", "jitter_p": "jitter_p",
             "greyscale": "greyscale_p"}
    return {names[k]: tuple(v) if k == "crop_scale" else v for k, v in (views or {}).items()}


@register_reward("crl")
class CRLReward(nn.Module):
    """CRL: reward 1 - sim(view1, view2); the encoder (own) minimises SimCLR's InfoNCE."""

    def __init__(self, features_dim: int, hidden: int = 128, out_dim: int = 128, temperature: float = 0.07,
                 encoder: nn.Module | None = None, shared_encoder: nn.Module | None = None,
                 generator: torch.Generator | None = None, train_shared: bool = False,
                 views: dict | None = None, view_stats: str = "update", draws: int = 1):
        super().__init__()
        self.head = CRLHead(features_dim, hidden, out_dim, temperature)
        self.draws = int(draws)
        self.view_args = view_arguments(views)
        self.encoder = encoder
        # The shared (policy) backbone is not a submodule here (the policy owns and saves it);
        # with train_shared the InfoNCE gradient reaches it through shared_parameters().
        self._shared = [shared_encoder] if shared_encoder is not None else []
        self.train_shared = bool(train_shared and shared_encoder is not None)
        self.generator = generator
        # "frozen": the InfoNCE's passes of augmented views through the *shared* backbone keep
        # its BatchNorm running statistics, which the policy acts with (issue 11; an own
        # encoder is only ever run on views, so it keeps "update").
        if view_stats not in ("update", "frozen"):
            raise ValueError(f"reward.view_stats {view_stats!r}; valid: update, frozen")
        self.view_stats = view_stats

    def shared_parameters(self) -> list[nn.Parameter]:
        """Parameters outside this module that the reward loss trains (the shared backbone)."""
        return list(self._shared[0].parameters()) if self.train_shared else []

    def _encode(self, x: torch.Tensor, grad: bool = False) -> torch.Tensor:
        """Views ``[B, 3, H, W]`` -> features ``[B, D]`` (pooled first, channels-last: ``encode_float``)."""
        if self.encoder is not None:
            return encode_float(self.encoder, x)
        with torch.set_grad_enabled(grad and self.train_shared):
            return encode_float(self._shared[0], x)

    def views(self, rgb: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = to_chw_float(rgb)
        return augment(x, self.generator, **self.view_args), augment(x, self.generator, **self.view_args)

    @torch.no_grad()
    def rewards(self, rgb, shared_feats) -> tuple[torch.Tensor, dict]:
        """``[B, H, W, 3]`` uint8 -> reward ``[B]``: 1 - sim of two views, the mean over
        ``draws`` independent pairs (1: the original CRL's single pair).

        Why more than one pair: at cpu scale 88-98 % of one pair's variance over frames is the
        draw of the views, not the frame (docs/baselines.md; ``scripts/probe_reward_noise.py`` at c5d28b6); the mean of n
        pairs divides that part by n at n times the cost."""
        if self.encoder is not None:
            self.encoder.eval()
        total, cache = 0.0, {}
        for i in range(self.draws):
            v1, v2 = self.views(rgb)
            f1, f2 = self._encode(v1), self._encode(v2)
            if i == 0 and self.encoder is None and not self.train_shared:
                cache = {"f1": f1, "f2": f2}  # the loss on a frozen shared encoder reuses the first pair
            total = total + (1.0 - self.head.similarity(f1, f2))
        return total / self.draws, cache

    def loss(self, rgb, shared_feats, cache: dict | None = None) -> dict[str, torch.Tensor]:
        if self.encoder is None and cache and "f1" in cache:
            f1, f2 = cache["f1"], cache["f2"]
        else:
            enc = self.encoder if self.encoder is not None else self._shared[0]
            was_training = enc.training
            enc.train()
            v1, v2 = self.views(rgb)
            freeze = self.encoder is None and self.view_stats == "frozen"
            with frozen_norm_stats(enc) if freeze else contextlib.nullcontext():
                f1, f2 = self._encode(v1, grad=True), self._encode(v2, grad=True)
            enc.train(was_training)
        return self.head.loss(f1, f2)


    @classmethod
    def from_config(cls, cfg: Reward, features_dim: int, make_backbone, policy_backbone: nn.Module | None,
                    generator: torch.Generator | None = None) -> nn.Module:
        """``reward.type=crl``: on an own backbone, on the policy backbone (frozen, or trained by
        the InfoNCE with ``encoder=shared``), or with the reward on a momentum copy of it."""
        if cfg.encoder == "momentum":
            return MomentumCRLReward(features_dim, cfg.crl_hidden, cfg.crl_out, cfg.temperature,
                                     policy_backbone, cfg.get("momentum", MOMENTUM), generator,
                                     views=cfg.views, view_stats=cfg.view_stats)
        own = cfg.encoder == "own"
        enc = make_backbone() if own else None
        return cls(features_dim, cfg.crl_hidden, cfg.crl_out, cfg.temperature, enc,
                   None if own else policy_backbone, generator, train_shared=cfg.encoder == "shared",
                   views=cfg.views, view_stats=cfg.view_stats, draws=cfg.draws)


class MomentumRNDReward(RNDReward):
    """RND on a momentum copy of the policy backbone (``rnd_alp_cpc``, appendix C): the
    novelty ||g(f_m(o)) - g_bar(f_m(o))||^2 with f_m the slow average of ``M_repr``; the
    reward loss trains the predictor g only."""

    def __init__(self, features_dim: int, hidden: int, out_dim: int, policy_backbone: nn.Module, momentum: float):
        super().__init__(features_dim, hidden, out_dim)
        self.momentum = MomentumEncoder(policy_backbone, momentum)

    def error(self, rgb, shared_feats) -> torch.Tensor:
        return self.head.error(self.momentum(rgb))

    def after_update(self) -> None:
        self.momentum.update()


class MomentumCRLReward(CRLReward):
    """CRL-ALP with SimCLR (``crl_alp_simclr``, appendix C): SimCLR's InfoNCE trains the
    policy backbone (as ``reward.encoder=shared``); the reward 1 - sim(view1, view2) is
    computed on a momentum copy of that backbone."""

    def __init__(self, features_dim: int, hidden: int, out_dim: int, temperature: float,
                 policy_backbone: nn.Module, momentum: float, generator: torch.Generator | None = None,
                 views: dict | None = None, view_stats: str = "update"):
        super().__init__(features_dim, hidden, out_dim, temperature, None, policy_backbone, generator,
                         train_shared=True, views=views, view_stats=view_stats)
        self.momentum = MomentumEncoder(policy_backbone, momentum)

    @torch.no_grad()
    def rewards(self, rgb, shared_feats) -> tuple[torch.Tensor, dict]:
        v1, v2 = self.views(rgb)
        self.momentum.encoder.eval()
        f1, f2 = self.momentum.encoder(v1), self.momentum.encoder(v2)
        return 1.0 - self.head.similarity(f1, f2), {}

    def after_update(self) -> None:
        self.momentum.update()


class RewardTrainer:
    """Computes a rollout's intrinsic rewards and trains the reward model with its own Adam."""

    def __init__(self, model: nn.Module, lr: float = 1e-4, epochs: int = 1, num_minibatches: int = 2,
                 max_grad_norm: float | None = None, grad_hook=None):
        self.model = model
        shared = getattr(model, "shared_parameters", lambda: [])()
        self.params = [p for p in [*model.parameters(), *shared] if p.requires_grad]
        self.optimizer = torch.optim.Adam(self.params, lr=lr)
        self.epochs, self.num_minibatches = epochs, num_minibatches
        self.max_grad_norm, self.grad_hook = max_grad_norm, grad_hook

    @torch.no_grad()
    def rewards(self, frames: torch.Tensor, feats: torch.Tensor | None, chunk: int = 256):
        """frames ``[B, H, W, 3]`` (o_1..o_T flattened), feats ``[B, D]`` -> raw rewards ``[B]``."""
        outs, caches = [], []
        for i in range(0, frames.shape[0], chunk):
            r, c = self.model.rewards(frames[i:i + chunk], None if feats is None else feats[i:i + chunk])
            outs.append(r)
            caches.append(c)
        cache = {k: torch.cat([c[k] for c in caches]) for k in caches[0]} if caches and caches[0] else {}
        return torch.cat(outs), cache

    def update(self, frames: torch.Tensor, feats: torch.Tensor | None, cache: dict,
               generator: torch.Generator | None = None) -> dict[str, float]:
        from alp.rl.ppo import NonFiniteLoss
        B = frames.shape[0]
        sums: dict[str, float] = {}
        count = 0
        for _ in range(self.epochs):
            for idx in torch.randperm(B, generator=generator).chunk(self.num_minibatches):
                sub = {k: v[idx] for k, v in cache.items()}
                out = self.model.loss(frames[idx], None if feats is None else feats[idx], sub)
                if not torch.isfinite(out["loss"]):
                    raise NonFiniteLoss(f"reward-model loss is {out['loss'].item()}")
                self.optimizer.zero_grad(set_to_none=True)
                out["loss"].backward()
                if self.grad_hook is not None:
                    self.grad_hook(self.params)
                if self.max_grad_norm:
                    nn.utils.clip_grad_norm_(self.params, self.max_grad_norm)
                self.optimizer.step()
                for k, v in out.items():
                    sums[k] = sums.get(k, 0.0) + float(v.detach() if torch.is_tensor(v) else v)
                count += 1
        return {k: v / max(count, 1) for k, v in sums.items()}


def build_reward_model(cfg: Reward | dict, features_dim: int, make_backbone, policy_backbone: nn.Module | None,
                       generator: torch.Generator | None = None) -> nn.Module | None:
    """The reward model of the typed ``reward:`` section ``cfg`` (a dict is validated into one;
    None for ``type: none``), built by its class in ``REWARDS``; ``make_backbone()`` builds a
    fresh backbone."""
    cfg = Reward.coerce(cfg)
    kind = cfg.type  # one of REWARDS or none, and reward.encoder one of four: the schema's checks
    if kind == "none":
        return None
    return REWARDS[kind].from_config(cfg, features_dim, make_backbone, policy_backbone, generator)
