"""Checks of an ``env:`` config section that start no engine, so a command can refuse a
bad value before it creates its output (a failed start leaves nothing behind)."""
from __future__ import annotations

import inspect

from alp.errors import UserError


def check_env_config(env_cfg: dict | None) -> None:
    """Raise a one-line UserError for an unknown key, scene, WAD or resolution in ``env_cfg``."""
    from alp.envs.doom_env import DoomEnv, make_env
    from alp.envs.vizdoom_game import parse_wxh, resolutions

    cfg = dict(env_cfg or {})
    res = cfg.get("resolution", inspect.signature(DoomEnv.__init__).parameters["resolution"].default)
    valid = resolutions()
    if not isinstance(res, str) or res.lower() not in valid:
        names = sorted(valid, key=parse_wxh)
        raise UserError(f"env.resolution {res!r}; valid: {', '.join(names)}")
    make_env(cfg).close()  # keys, scenes and WADs, obs_size; an engine starts only at reset()
