"""What names a node of the grid: ``Node``, and the key hashing (``make_key``, ``file_hash``,
``code_version``). Apart from ``alp.reproduce.graph`` so that the probe table's planning
(``alp.reproduce.probes``), which the planner calls, can make nodes without importing it back.
"""
from __future__ import annotations

import functools
import hashlib
import json
from dataclasses import dataclass, field


def code_version(kind: str) -> dict:
    """What decides a node's code: its kind's declared result version and the libraries' versions."""
    import torch
    import vizdoom

    from alp.provenance import RESULT_VERSIONS

    return {"result_version": RESULT_VERSIONS[kind], "torch": torch.__version__, "vizdoom": vizdoom.__version__}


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
