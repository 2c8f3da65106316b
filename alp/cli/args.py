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
                   help=f"{what}: a split name (train, test) or comma-separated wad:MAP, e.g. freedoom1:E1M1,E1M2")
