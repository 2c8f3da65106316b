"""Arguments that several commands share."""
from __future__ import annotations

import argparse

from alp.protocol import SCALES


def add_scale_args(p: argparse.ArgumentParser) -> None:
    """``--scale`` and the trailing ``key=value`` config overrides."""
    p.add_argument("--scale", choices=list(SCALES), default="smoke",
                   help="set of config values to use (default: smoke)")
    p.add_argument("overrides", nargs="*", metavar="key=value", help="config overrides, e.g. env.resolution=256x192")


def add_scenes_arg(p: argparse.ArgumentParser, what: str = "maps to use") -> None:
    p.add_argument("--scenes", default=None, metavar="LIST",
                   help=f"{what}: a split name (train, test), comma-separated wad:MAP (an item without a "
                        f"WAD is in the previous item's: freedoom1:E1M1,E1M2), or a .wad path (all its maps)")


def check_scenes_override(overrides: list[str], scenes: str, flag: str) -> None:
    """Refuse an ``env.scenes=...`` override that names other maps than ``flag`` (``--split
    test``, ``--scenes LIST``) gives as ``scenes``: one of them would be silently ignored."""
    from alp.envs.scenes import resolve_scenes
    from alp.errors import UserError

    typed = [o for o in overrides if o.split("=", 1)[0].strip() == "env.scenes"]
    if not typed:
        return
    from alp.config import parse_overrides

    value = parse_overrides(typed[-1:])["env"]["scenes"]
    if [s.name for s in resolve_scenes(value)] != [s.name for s in resolve_scenes(scenes)]:
        raise UserError(f"{typed[-1]} conflicts with {flag}; valid: give the maps once, with "
                        f"{flag.split()[0]} or env.scenes, not both")
