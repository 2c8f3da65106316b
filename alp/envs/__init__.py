"""Simulator backends behind a small interface: ``make_env`` and ``make_vector_env``.

ViZDoom is the embedded default. Another backend (Habitat, when installed) only needs
to provide a gymnasium env with the same observation (``{"rgb"}``), actions and
``info`` keys (``pose``, ``scene``, ``depth``, ``instances``, ``objects``).
"""
from alp.envs.doom_env import ACTION_NAMES, DoomEnv, make_env  # noqa: F401
from alp.envs.scenes import SPLITS, resolve_scene, resolve_scenes  # noqa: F401

ENV_ID = "alp/Doom-v0"  # gymnasium.make(ENV_ID, scenes=..., render_mode="rgb_array", ...)


def _register() -> None:
    import gymnasium as gym

    if ENV_ID not in gym.registry:  # importing twice (or a reload) must not warn
        gym.register(ENV_ID, entry_point="alp.envs.doom_env:DoomEnv", max_episode_steps=None)


_register()


def make_vector_env(env_cfg: dict | None, num_envs: int, seed: int = 0, **kw):
    from alp.envs.vector import DoomVectorEnv

    return DoomVectorEnv(env_cfg or {}, num_envs=num_envs, seed=seed, **kw)
