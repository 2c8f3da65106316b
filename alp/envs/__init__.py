"""Simulator backends behind a small interface: ``make_env`` and ``make_vector_env``.

ViZDoom is the embedded default. Another backend (Habitat, when installed) only needs
to provide a gymnasium env with the same observation (``{"rgb"}``), actions and
``info`` keys (``pose``, ``scene``, ``depth``, ``instances``, ``objects``).

For other libraries: ``gymnasium.make("alp/Doom-v0", obs="rgb")`` (a plain image ``Box``),
``gymnasium.make_vec("alp/Doom-v0", num_envs=N, vectorization_mode="vector_entry_point")``
(``DoomVectorEnv``), and the reward wrappers of ``alp.envs.wrappers`` (the env's own
reward is 0). See docs/clients.md.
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

ENV_ID = "alp/Doom-v0"  # gymnasium.make(ENV_ID, scenes=..., render_mode="rgb_array", obs="dict"|"rgb", ...)


def vector_entry_point(num_envs: int = 1, seed: int = 0, context: str = "spawn", timeout: float = 120.0,
                       max_episode_steps: int | None = None, **env_kwargs):
    """``gymnasium.make_vec(ENV_ID, num_envs=N, vectorization_mode="vector_entry_point", **env_kwargs)``:
    alp's ``DoomVectorEnv`` (restarted workers, frames in shared memory), whose worker ``i``
    is seeded ``seed + i``; ``env_kwargs`` are ``DoomEnv``'s (scenes, resolution, obs, ...).
    ``max_episode_steps`` (which gymnasium passes when given) is ``DoomEnv``'s ``max_steps``."""
    if max_episode_steps is not None:
        env_kwargs["max_steps"] = max_episode_steps
    from alp.envs.vector import DoomVectorEnv

    return DoomVectorEnv(env_kwargs, num_envs=num_envs, seed=seed, context=context, timeout=timeout)


def _register() -> None:
    import gymnasium as gym

    if ENV_ID not in gym.registry:  # importing twice (or a reload) must not warn
        gym.register(ENV_ID, entry_point="alp.envs.doom_env:DoomEnv", max_episode_steps=None,
                     vector_entry_point="alp.envs:vector_entry_point")


_register()


def make_vector_env(env_cfg, num_envs: int, seed: int = 0, **kw):
    """``num_envs`` DoomEnvs in worker processes from a config's ``env:`` section (typed, as
    ``cfg.env``, or a dict of DoomEnv's arguments; None: DoomEnv's defaults), worker ``i`` seeded
    ``seed + i``. The workers get the section's plain dict."""
    from alp.envs.vector import DoomVectorEnv

    env_cfg = env_cfg.to_dict() if hasattr(env_cfg, "to_dict") else env_cfg
    return DoomVectorEnv(env_cfg or {}, num_envs=num_envs, seed=seed, **kw)
