"""The single ``alp`` command: every argparse parser and command handler of alp lives in
this package, and only here (``tests/test_architecture.py`` checks it).

Each module below adds its subcommands with ``add_commands(subparsers)``; each parser sets
``func(args) -> int``. The handlers turn arguments into calls of the library packages
(``alp.envs``, ``alp.data``, ``alp.rl``, ``alp.downstream``, ...), which never import this
package. Errors that users cause (bad config key, unknown map, missing file) are printed
as one line and exit with status 2.

    alp.cli.envs        scenes, collect-eval, show, show-map
    alp.cli.data        check
    alp.cli.bench       bench env|pretrain|finetune
    alp.cli.pretrain    pretrain, eval-policy
    alp.cli.downstream  finetune, evaluate, show-predictions
    alp.cli.probe       probe (frozen probes of a representation)
    alp.cli.smoke       smoke (one method end to end)
    alp.cli.reproduce   reproduce (the README's main job: the paper's tables)
"""
from __future__ import annotations

import argparse
import sys

from alp.cli.args import add_scale_args  # noqa: F401 - the shared arguments, re-exported
from alp.cli import bench, data, downstream, envs, pretrain, probe, reproduce, smoke

# In the order `alp --help` lists them.
COMMAND_MODULES = (envs, data, bench, pretrain, downstream, probe, smoke, reproduce)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="alp", description="Action-Aware Embodied Learning for Perception (ViZDoom).")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for mod in COMMAND_MODULES:
        mod.add_commands(sub)
    return parser


# What continues a command that an OSError (a full disk) stopped half way.
RESUME_HINTS = {"collect-eval": "then rerun, with --resume if --out holds a partial dataset",
                "pretrain": "then rerun, with --resume if --out holds a checkpoint.pt",
                "finetune": "then rerun, with --resume if --out holds checkpoints/last.pt",
                "reproduce": "then rerun the same command (finished nodes are kept)"}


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
    except UserError as e:
        print(f"alp {args.command}: error: {_one_line(e)}", file=sys.stderr)
        return 2
    except OSError as e:  # a full disk, a read-only or missing path: one line, not a traceback
        from alp.errors import os_error_message

        # errno None: re-raised from a DataLoader worker, whose message holds the worker's line
        line = os_error_message(e, RESUME_HINTS.get(args.command, "")) if e.errno is not None else _one_line(e)
        print(f"alp {args.command}: error: {line}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"alp {args.command}: interrupted", file=sys.stderr)
        return 130
