"""Reward wrappers for ``alp/Doom-v0``: alp's exploration rewards for any library's agent.

    import gymnasium as gym
    import alp.envs
    from alp.envs.wrappers import RNDRewardWrapper, CoverageRewardWrapper

    env = RNDRewardWrapper(gym.make("alp/Doom-v0", obs="rgb", labels=False))   # RND novelty, trained online
    env = CoverageRewardWrapper(gym.make("alp/Doom-v0"))                       # new floor cells per step

The env's own reward is 0 on every step; these add the rewards alp's trainer explores with
(``RNDRewardWrapper``, ``CRLRewardWrapper``, ``CoverageRewardWrapper``, the base
``IntrinsicRewardWrapper``). See ``alp.rl.wrappers`` for what each computes and the update
cadence, and docs/clients.md for Stable-Baselines3 with them.

Why this module only names them: the wrappers run the trainer's own code (the reward models,
``RewardTrainer`` and ``RewardNormalizer`` of ``alp.rl.rewards``; ``CoverageTracker`` of
``alp.eval.maps``), and the import rule (docs/architecture.md) puts ``alp.envs`` below
``alp.rl`` and ``alp.eval``. So the code is ``alp.rl.wrappers``, and this module loads it on
the first use of a name (PEP 562): ``import alp.envs`` and ``import alp.envs.wrappers`` load no
``alp.rl``, and no module of alp imports this one (tests/test_architecture.py checks that).
"""
from __future__ import annotations

import importlib

__all__ = ["IntrinsicRewardWrapper", "RNDRewardWrapper", "CRLRewardWrapper", "CoverageRewardWrapper", "frame_of"]
_HOME = "alp.rl.wrappers"


def __getattr__(name: str):
    if name in __all__:
        return getattr(importlib.import_module(_HOME), name)
    raise AttributeError(f"module 'alp.envs.wrappers' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted([*globals(), *__all__])
