"""The learning-rate schedule of a fine-tune: linear warm-up, then cosine, step or constant."""
from __future__ import annotations

import math

import torch

from alp.errors import UserError


def lr_lambda(step: int, *, max_steps: int, warmup_steps: int, warmup_factor: float, schedule: str,
              milestones: list[float] = (), gamma: float = 0.1, min_factor: float = 0.0) -> float:
    """Multiplier of the base lr at ``step``: linear warm-up, then cosine or step decay.

    ``milestones`` are fractions of ``max_steps`` (detectron2's 3x: [0.67, 0.89]).
    """
    if warmup_steps > 0 and step < warmup_steps:
        warm = warmup_factor + (1 - warmup_factor) * step / warmup_steps
    else:
        warm = 1.0
    if schedule == "cosine":
        t = min(1.0, step / max(1, max_steps))
        decay = min_factor + (1 - min_factor) * 0.5 * (1 + math.cos(math.pi * t))
    elif schedule == "step":
        decay = gamma ** sum(step >= m * max_steps for m in milestones)
    elif schedule == "constant":
        decay = 1.0
    else:
        raise UserError(f"unknown lr schedule {schedule!r}; valid: cosine, step, constant")
    return warm * decay


def build_scheduler(optimizer: torch.optim.Optimizer, tcfg, max_steps: int | None = None
                    ) -> torch.optim.lr_scheduler.LambdaLR:
    """LambdaLR of :func:`lr_lambda` with a checked ``train`` section's (typed or a dict)
    ``max_steps`` (or ``max_steps`` given), ``warmup_steps``, ``warmup_factor``, ``schedule``,
    ``milestones`` and ``gamma`` (the schema checks the schedule's name; LambdaLR calls the
    multiplier at step 0 as it is built)."""
    kw = {k: tcfg[k] for k in ("warmup_steps", "warmup_factor", "schedule", "milestones", "gamma")}
    kw["max_steps"] = tcfg["max_steps"] if max_steps is None else max_steps
    return torch.optim.lr_scheduler.LambdaLR(optimizer, lambda s: lr_lambda(s, **kw))
