"""The single ``alp`` command. Each stage adds its own subcommands.

Subcommand modules expose ``add_commands(subparsers)``; each parser sets
``func(args) -> int``. Errors that users cause (bad config key, unknown map, missing
file) are printed as one line and exit with status 2.
"""
from __future__ import annotations

import argparse
import importlib
import sys

# Modules that contribute subcommands; a plain list says what runs.
COMMAND_MODULES = [
    "alp.envs.commands",        # collect-eval, show, show-map
    "alp.data.commands",        # check
    "alp.bench",                # bench env|pretrain|finetune
    "alp.rl.commands",          # pretrain, eval-policy
    "alp.downstream.commands",  # finetune, evaluate, show-predictions
    "alp.pipeline",             # smoke (one method end to end)
    "alp.reproduce.commands",   # reproduce (the README's main job: the paper's tables)
]


def add_scale_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scale", choices=["smoke", "cpu", "paper"], default="smoke",
                   help="set of config values to use (default: smoke)")
    p.add_argument("overrides", nargs="*", metavar="key=value", help="config overrides, e.g. env.resolution=256x192")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="alp", description="Action-Aware Embodied Learning for Perception (ViZDoom).")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        try:
            mod = importlib.import_module(name)
        except ModuleNotFoundError as e:
            if e.name == name:  # a stage not built yet
                continue
            raise
        mod.add_commands(sub)
    return parser


def _one_line(e: BaseException) -> str:
    """The user's part of an error's message, on one line. A DataLoader worker's error comes
    back as "Caught UserError in DataLoader worker process 0." plus the worker's traceback,
    whose last line holds the message."""
    lines = [l for l in str(e).splitlines() if l.strip()]
    if len(lines) > 1 and lines[0].startswith("Caught "):
        last = lines[-1]
        return last.split(": ", 1)[1] if last.split(": ", 1)[0].endswith("Error") else last
    return lines[0] if lines else type(e).__name__


def main(argv: list[str] | None = None) -> int:
    from alp.errors import UserError

    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 0
    try:
        return int(args.func(args) or 0)
    except (UserError, FileNotFoundError) as e:
        print(f"alp {args.command}: error: {_one_line(e)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"alp {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
