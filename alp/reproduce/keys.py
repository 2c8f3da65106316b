"""What names a node of the grid: ``Node``, and the key hashing (``make_key``, ``file_hash``,
``code_version``). Apart from ``alp.reproduce.graph`` so that the probe table's planning
(``alp.reproduce.probes``), which the planner calls, can make nodes without importing it back.
"""
from __future__ import annotations

import functools
import hashlib
import json
from dataclasses import dataclass, field


# The version of what a key hashes, in every node's key (through ``code_version``). Bump it when
# the same key could otherwise name a different computation, or a different key the same one.
#   1 (unwritten): configs left some keys unset, their meaning in code, and shims kept old keys
#   2 (issue 31): the configs carry those defaults explicitly (ppo.normalize_advantages,
#     ppo.overlap, reward.view_stats, reward.draws, speed.bf16, detect's model.roi_backward,
#     depth's model.channels_last) and the shims are gone (speed.legacy_update, train.bf16).
#     Caches made before are recomputed, not silently reused under the new meaning. Published
#     results (docs/results-*) keep their old keys in their files: the report reads those.
KEY_VERSION = 2


def code_version(kind: str) -> dict:
    """What decides a node's code: the key format's version (``KEY_VERSION``), its kind's
    declared result version and the libraries' versions."""
    import torch
    import vizdoom

    from alp.provenance import RESULT_VERSIONS

    return {"key_version": KEY_VERSION, "result_version": RESULT_VERSIONS[kind], "torch": torch.__version__,
            "vizdoom": vizdoom.__version__}


@functools.lru_cache(maxsize=None)
def file_hash(path: str) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()[:16]


def make_key(obj) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=_plain).encode()).hexdigest()[:16]


def _plain(obj):
    """json's fallback: a typed config as its plain dict (the key of the same config as a dict),
    anything else as its str."""
    return obj.to_dict() if hasattr(obj, "to_dict") else str(obj)


@dataclass
class Node:
    """One step of the grid. ``argv`` lists the ``alp`` commands it runs (paths filled in);
    ``dir`` is where it works, under the cache root."""
    name: str
    kind: str
    key: str
    deps: tuple[str, ...]
    dir: str
    spec: dict = field(default_factory=dict)

    def to_json(self) -> dict:
        return {"name": self.name, "kind": self.kind, "key": self.key, "deps": list(self.deps), "dir": self.dir,
                "spec": self.spec}
