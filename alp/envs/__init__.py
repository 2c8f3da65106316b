"""Simulator backends behind a small interface: ``make_env`` and ``make_vector_env``.

ViZDoom is the embedded default. Another backend (Habitat, when installed) only needs
to provide a gymnasium env with the same observation (``{"rgb"}``), actions and
``info`` keys (``pose``, ``scene``, ``depth``, ``instances``, ``objects``).
"""
from alp.envs.scenes import SPLITS, resolve_scene, resolve_scenes  # noqa: F401
from alp.protocol import ACTION_NAMES  # noqa: F401

# ``DoomEnv`` and friends are imported on first use, so that ``alp.envs`` (and the modules
# under it that need no engine: scenes, geometry, categories) import without ViZDoom.
_LAZY = {"DoomEnv": "alp.envs.doom_env", "make_env": "alp.envs.doom_env"}


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'alp.envs' has no attribute {name!r}")

ENV_ID = "alp/Doom-v0"  # gymnasium.make(ENV_ID, scenes=..., render_mode="rgb_array", ...)


def _register() -> None:
    import gymnasium as gym

    if ENV_ID not in gym.registry:  # importing twice (or a reload) must not warn
        gym.register(ENV_ID, entry_point="alp.envs.doom_env:DoomEnv", max_episode_steps=None)


_register()


def make_vector_env(env_cfg: dict | None, num_envs: int, seed: int = 0, **kw):
    from alp.envs.vector import DoomVectorEnv

    return DoomVectorEnv(env_cfg or {}, num_envs=num_envs, seed=seed, **kw)
