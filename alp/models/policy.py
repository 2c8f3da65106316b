"""The exploration policy: backbone ⊕ previous-action embedding -> LSTM -> actor, critic.

As the paper's appendix B (DD-PPO's agent without the goal encoder): the visual feature
of ``M_repr`` is concatenated with an embedding of the previous action, passed through a
one-layer LSTM (hidden 512), and linear heads give the action logits and the value.
``core="gru"`` swaps the LSTM for a GRU (Sample Factory's default core, for ``ppo_sf``).

The recurrent state is one tensor ``[N, L, hidden]`` with L = 2 (h, c) for the LSTM and
L = 1 (h) for the GRU, so storage and checkpoints need not know which core runs.
"""
from __future__ import annotations

import torch
import torch.nn as nn
from torch.distributions import Categorical

from alp.models.backbone import Backbone


def encode_rgb(backbone: nn.Module, rgb: torch.Tensor) -> torch.Tensor:
    """``[B, H, W, 3]`` uint8 frames -> backbone features ``[B, D]``.

    For the ResNet ``Backbone`` with its 2x2 input pool this pools *before* normalising:
    both are linear, so it is the same function as ``backbone(x)`` (up to rounding), but
    the per-pixel float work runs at a quarter of the pixels, which halves the cost of a
    thin backbone's forward pass on a CPU.
    """
    if has_input_stage(backbone) and rgb.dtype == torch.uint8:
        return encode_inputs(backbone, prepare_inputs(backbone, rgb))
    return backbone(rgb.permute(0, 3, 1, 2))  # [B, H, W, 3] -> [B, 3, H, W]


def has_input_stage(backbone: nn.Module) -> bool:
    """Whether ``encode_rgb`` splits into a parameter-free ``prepare_inputs`` and ``encode_inputs``."""
    return isinstance(backbone, Backbone) and isinstance(backbone.input_pool, nn.AvgPool2d)


def prepare_inputs(backbone: nn.Module, rgb: torch.Tensor) -> torch.Tensor:
    """``[B, H, W, 3]`` uint8 -> the body's input ``[B, 3, H/2, W/2]`` float, channels-last in
    memory (pooled, then normalised). It has no parameters, so a PPO update computes it once
    per frame for all its epochs (``PPO.prepare_inputs``)."""
    x = backbone.input_pool(rgb.permute(0, 3, 1, 2).float()).mul_(1.0 / 255.0)  # AvgPool2x2: avg_pool2d, faster
    return (x - backbone.mean) / backbone.std


def encode_inputs(backbone: nn.Module, x: torch.Tensor) -> torch.Tensor:
    """Prepared inputs ``[B, 3, h, w]`` -> features ``[B, C]``. Channels-last, as the pooled
    frames come (measured 1.5x faster than NCHW for the thin ResNet's forward on a CPU)."""
    x = x.contiguous(memory_format=torch.channels_last)
    return backbone.body.forward_stages(x)[-1].mean(dim=(2, 3))  # [B, C, h, w] -> [B, C]


def encode_float(backbone: nn.Module, x: torch.Tensor) -> torch.Tensor:
    """Float images ``[B, 3, H, W]`` in [0, 1] (augmented views) -> features ``[B, D]``.

    For the ResNet ``Backbone`` with its input pool, as :func:`encode_rgb`: pooled before it is
    normalised and run channels-last, the same function as ``backbone(x)`` up to float rounding
    and 1.3-1.4x faster for the thin backbone's forward and backward on a CPU (CRL's encoder on
    its views, docs/benchmarks.md). Any other backbone runs as it is."""
    if not has_input_stage(backbone):
        return backbone(x)
    return encode_inputs(backbone, (backbone.input_pool(x) - backbone.mean) / backbone.std)


class ActorCritic(nn.Module):
    """Recurrent actor-critic. ``prev_action`` uses index 0 for "none" and a+1 for action a."""

    CORES = {"lstm": (nn.LSTM, 2), "gru": (nn.GRU, 1)}

    def __init__(self, backbone: nn.Module, num_actions: int = 3, hidden_size: int = 512,
                 action_embed_dim: int = 32, detach_backbone: bool = False, core: str = "lstm"):
        super().__init__()
        if core not in self.CORES:
            raise ValueError(f"model.core {core!r}; valid: {', '.join(self.CORES)}")
        self.backbone = backbone
        self.num_actions = num_actions
        self.hidden_size = hidden_size
        # detach_backbone: the policy reads the features but PPO does not train them.
        self.detach_backbone = detach_backbone
        self.prev_action_embed = nn.Embedding(num_actions + 1, action_embed_dim)
        rnn, self.state_layers = self.CORES[core]
        self.core_type = core
        # registered where ``self.lstm`` was (same parameter order); checkpoints that name it
        # ``lstm.*`` (before the rename) load through ``_load_from_state_dict``
        self.core = rnn(backbone.features_dim + action_embed_dim, hidden_size)
        self.actor = nn.Linear(hidden_size, num_actions)
        self.critic = nn.Linear(hidden_size, 1)
        nn.init.orthogonal_(self.actor.weight, gain=0.01)
        nn.init.zeros_(self.actor.bias)
        nn.init.orthogonal_(self.critic.weight)
        nn.init.zeros_(self.critic.bias)

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        """Checkpoints written before the core was renamed call it ``lstm`` (for either core)."""
        old = prefix + "lstm."
        for k in [k for k in state_dict if k.startswith(old)]:
            state_dict[prefix + "core." + k[len(old):]] = state_dict.pop(k)
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    def initial_state(self, num_envs: int, device=None) -> torch.Tensor:
        """Zero recurrent state ``[N, L, hidden]`` (L = 2: h and c stacked; L = 1 for the GRU)."""
        return torch.zeros(num_envs, self.state_layers, self.hidden_size, device=device)

    def encode(self, rgb: torch.Tensor) -> torch.Tensor:
        """``[B, H, W, 3]`` uint8 -> features ``[B, D]``."""
        return encode_rgb(self.backbone, rgb)

    def has_input_stage(self) -> bool:
        return has_input_stage(self.backbone)

    def prepare_inputs(self, rgb: torch.Tensor) -> torch.Tensor:
        """``[B, H, W, 3]`` uint8 -> the backbone body's inputs (see :func:`prepare_inputs`)."""
        return prepare_inputs(self.backbone, rgb)

    def encode_inputs(self, x: torch.Tensor) -> torch.Tensor:
        """Prepared inputs ``[B, 3, h, w]`` -> features ``[B, D]``: ``encode`` without its input stage."""
        return encode_inputs(self.backbone, x)

    def unroll(self, feats: torch.Tensor, prev_actions: torch.Tensor, state: torch.Tensor,
             masks: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Run the recurrent core over a sequence.

        feats ``[T, N, D]``, prev_actions ``[T, N]`` (0 = none), state ``[N, L, hidden]``,
        masks ``[T, N]`` (0 where o_t starts an episode, which zeroes the state first).
        Returns outputs ``[T, N, hidden]`` and the final state ``[N, L, hidden]``.
        """
        if self.detach_backbone:
            feats = feats.detach()
        x = torch.cat([feats, self.prev_action_embed(prev_actions)], dim=-1)  # [T, N, D+E]
        hs = state.transpose(0, 1).contiguous()  # [L, N, hidden]: one layer, L = (h, c) or (h,)
        outs = []
        T = x.shape[0]
        t = 0
        # Run cuDNN-friendly chunks between the time steps where any env resets.
        resets = (masks[1:] == 0).any(dim=1).nonzero().flatten().add(1).tolist()
        for end in resets + [T]:
            if end == t:
                continue
            hs = hs * masks[t].view(1, -1, 1)
            if self.state_layers == 2:
                out, (h, c) = self.core(x[t:end], (hs[0:1].contiguous(), hs[1:2].contiguous()))
                hs = torch.cat([h, c])
            else:
                out, hs = self.core(x[t:end], hs)
            outs.append(out)
            t = end
        return torch.cat(outs), hs.transpose(0, 1)

    def heads(self, core_out: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.actor(core_out), self.critic(core_out).squeeze(-1)

    @torch.no_grad()
    def act(self, feats: torch.Tensor, prev_actions: torch.Tensor, state: torch.Tensor,
            masks: torch.Tensor, deterministic: bool = False, generator: torch.Generator | None = None):
        """One step for N envs: feats ``[N, D]`` -> (action, log_prob, value ``[N]``, state).

        ``generator``: draw the actions from it instead of torch's global generator (the acting
        thread of overlapped rollouts, whose update thread draws from the global one); the same
        draw as ``Categorical.sample`` for the same generator state."""
        out, state = self.unroll(feats.unsqueeze(0), prev_actions.unsqueeze(0), state, masks.unsqueeze(0))
        logits, value = self.heads(out[0])
        dist = Categorical(logits=logits)
        if deterministic:
            action = logits.argmax(-1)
        elif generator is not None:
            action = torch.multinomial(dist.probs, 1, True, generator=generator).squeeze(-1)
        else:
            action = dist.sample()
        return action, dist.log_prob(action), value, state

    @torch.no_grad()
    def value(self, feats, prev_actions, state, masks) -> torch.Tensor:
        out, _ = self.unroll(feats.unsqueeze(0), prev_actions.unsqueeze(0), state, masks.unsqueeze(0))
        return self.heads(out[0])[1]

    def evaluate_actions(self, feats: torch.Tensor, prev_actions: torch.Tensor, state: torch.Tensor,
                         masks: torch.Tensor, actions: torch.Tensor):
        """Sequence features ``[T, N, D]`` -> log_prob, value, entropy, each ``[T, N]``."""
        out, _ = self.unroll(feats, prev_actions, state, masks)
        logits, value = self.heads(out)
        dist = Categorical(logits=logits)
        return dist.log_prob(actions), value, dist.entropy()
