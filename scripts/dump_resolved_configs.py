"""Print every shipped config resolved at every scale, one ``config scale key = value (type)`` line per leaf.

Run it on two checkouts and diff the outputs to see what a change to the config loader or the
YAML files moves (issue 9 B.3 was checked this way: before and after the typed config)::

    PYTHONPATH=OLD python scripts/dump_resolved_configs.py > before.txt
    PYTHONPATH=NEW python scripts/dump_resolved_configs.py > after.txt
    diff before.txt after.txt

Only the loader's public API (``load_config``, ``CONFIG_DIR``, ``SCALES``) is used, so the
script runs on old and new checkouts alike.
"""
from __future__ import annotations

import sys

from alp.config import CONFIG_DIR, SCALES, load_config


def leaves(node, prefix=""):
    """``(dotted key, value)`` for every non-mapping value under ``node``, sorted by key."""
    if isinstance(node, dict):
        for k in sorted(node):
            yield from leaves(node[k], f"{prefix}.{k}" if prefix else str(k))
    else:
        yield prefix, node


def main() -> int:
    names = sorted(p.stem for p in CONFIG_DIR.glob("*.yaml"))  # the _bases too: reproduce loads _pretrain
    for name in names:
        for scale in (None, *SCALES):
            try:
                cfg = load_config(name, scale)
                cfg = cfg.to_dict() if hasattr(cfg, "to_dict") else cfg  # a typed config (issue 31) or a dict
            except Exception as e:  # noqa: BLE001 - printed, so a config that stops loading shows in the diff
                print(f"{name} {scale} ERROR {type(e).__name__}: {e}")
                continue
            for key, val in leaves(cfg):
                print(f"{name} {scale} {key} = {val!r} ({type(val).__name__})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
