"""The requested tables -> the nodes they need, each with a cache key.

Node kinds and what each runs (every one is an ``alp`` command a user could type):

    eval/SPLIT                         alp collect-eval --split SPLIT          (no inputs)
    pretrain/METHOD/sS                 alp pretrain --config ... seed=S        (the frames' run, for SimCLR/CPC)
    policy/METHOD/sS                   alp eval-policy RUN --split test        (pretrain: coverage, trajectory map)
    finetune/TASK/REPR@DATA/sS         alp finetune TASK --data ... --init ... (pretrain of DATA, of REPR)
    evaluate/TASK/REPR@DATA/sS/SPLIT   alp evaluate, show-predictions          (finetune, eval/SPLIT)
    probe/REPR/sS                      alp probe REPR --data ... --eval ...    (pretrain of REPR, eval/probe,
                                                                               eval/SPLIT)

A node's key hashes its resolved config (paths of inputs left out), its inputs' keys, and the
code version that matters to it: the key format's version (``alp.reproduce.keys.KEY_VERSION``,
bumped when what a key hashes changes meaning), the declared result version of its kind
(``alp.provenance.RESULT_VERSIONS``, bumped with any change that alters results) and the
versions of torch and vizdoom. Same key: same result, so the cache serves it; a changed
config, input or result version gives a new key and the node (and everything below it)
reruns. The source hash of the packages it runs is recorded beside the key (``spec.source``),
so the report can say which results older source produced; it is not in the key, because
a refactor that keeps results must not throw away hours of finished nodes.
"""
from __future__ import annotations

import copy
import functools
import hashlib
from dataclasses import dataclass, field
from pathlib import Path

from alp.config import CONFIG_DIR, ConfigError, load_config
from alp.errors import UserError
from alp.reproduce import tables as T
from alp.reproduce.keys import Node, code_version, file_hash, make_key  # noqa: F401 (their old home)

PACKAGE = Path(__file__).resolve().parent.parent
# Source that each kind of node runs: hashed into its record (provenance), not into its key.
CODE = {
    "eval": ("envs", "data", "config.py"),
    "pretrain": ("envs", "data", "models", "rl", "eval/maps.py", "config.py"),
    "policy": ("envs", "data", "models", "rl", "eval/maps.py", "config.py"),
    "finetune": ("data", "models", "downstream", "config.py"),
    "evaluate": ("data", "models", "downstream", "eval", "config.py"),
    "probe": ("data", "models", "downstream", "eval", "config.py"),
}
# eval-policy episodes per test scene and their length (None: the run's episode length).
POLICY_EPISODES = {"smoke": (1, 64), "cpu": (2, None), "cpu-long": (2, None), "paper": (4, None)}
OVERRIDE_TARGETS = ("pretrain", "finetune", "detect", "depth", "collect_eval", "probe")


@functools.lru_cache(maxsize=None)
def _hash_sources(parts: tuple[str, ...]) -> str:
    h = hashlib.sha256()
    for part in parts:
        p = PACKAGE / part
        files = sorted(p.rglob("*.py")) if p.is_dir() else [p]
        for f in files:
            h.update(str(f.relative_to(PACKAGE)).encode() + b"\0" + f.read_bytes() + b"\0")
    return h.hexdigest()[:16]


def source_hash(kind: str) -> str:
    """A hash of the source files a node of ``kind`` runs (recorded, not keyed)."""
    return _hash_sources(CODE[kind])


def learner_threads(cfg: dict) -> int:
    """Torch threads a pretraining config's update runs on (0: torch's default, all cores)."""
    # an SSL config has neither key (0); ``or`` so that learner_threads 0 falls back to torch_threads
    return cfg.get("learner_threads") or cfg.get("torch_threads") or 0


@dataclass
class Plan:
    scale: str
    seeds: int
    tables: list[str]
    nodes: dict[str, Node]
    # table id -> list of {"label", "status" ("ok" or why not), "evaluate": {"task/split/seed": node name}}
    rows: dict[str, list[dict]]
    methods: dict[str, dict]  # method -> {"status", "pretrain": [node names], "policy": [node names]}
    # [{"representation", "label", "status", "probe": [node names per seed]}] (alp.reproduce.probes)
    probes: list[dict] = field(default_factory=list)


def parse_overrides(items: list[str]) -> dict[str, list[str]]:
    """``["detect.train.max_steps=20", "rnd.ppo.lr=1e-3"]`` -> ``{"detect": ["train.max_steps=20"], ...}``.

    The first dotted part names what the value applies to: ``pretrain`` (every method), a method
    of ``tables.METHODS``, ``finetune`` (both tasks), ``detect``, ``depth``, ``collect_eval`` or ``probe``.
    """
    out: dict[str, list[str]] = {}
    valid = (*OVERRIDE_TARGETS, *T.METHODS)
    for item in items:
        target, _, rest = item.partition(".")
        if "=" not in item or not rest or "=" in target:
            raise UserError(f"override {item!r} must look like TARGET.key=value, e.g. detect.train.max_steps=20 "
                            f"(TARGET: {', '.join(valid)})")
        if target not in valid:
            raise UserError(f"override {item!r}: unknown target {target!r}; valid: {', '.join(valid)}")
        out.setdefault(target, []).append(rest)
    return out


# Keys that change when a node's processes run, never what they compute: left out of its key,
# so that a cache stays valid across them (a pretraining run's overlap_worker_nice: a priority)
SCHEDULING_KEYS = ("overlap_worker_nice",)


def _strip(cfg: dict, *keys: str) -> dict:
    """A copy of ``cfg`` without ``keys`` (dotted): paths of inputs, which the key replaces by their keys."""
    cfg = copy.deepcopy(cfg)
    for k in keys:
        node, parts = cfg, k.split(".")
        for p in parts[:-1]:
            node = node.get(p, {}) if isinstance(node, dict) else {}
        if isinstance(node, dict):
            node.pop(parts[-1], None)
    return cfg


class Planner:
    """Builds a :class:`Plan`; ``cache`` is the root directory the nodes work in."""

    def __init__(self, scale: str, seeds: int, cache: Path, overrides: dict[str, list[str]] | None = None,
                 weights: dict[str, str] | None = None):
        self.scale, self.seeds, self.cache = scale, int(seeds), Path(cache)
        self.ov = overrides or {}
        self.weights = {k: str(Path(v).resolve()) for k, v in (weights or {}).items()}
        for k, v in self.weights.items():
            if k not in T.WEIGHTS:
                raise UserError(f"--weights {k}=...: unknown name; valid: {', '.join(T.WEIGHTS)}")
            if not Path(v).is_file():
                raise UserError(f"--weights {k}={v}: no such file")
        self.nodes: dict[str, Node] = {}
        self._status: dict[str, str] = {}
        self._record_frames = {src for m in T.METHODS.values() if m.frames_from and self._config_exists(m)
                               for src in [m.frames_from]}
        self._validate_overrides()

    # ---- helpers ----------------------------------------------------------------------
    @staticmethod
    def _config_exists(m: T.Method) -> bool:
        return (CONFIG_DIR / f"{m.config}.yaml").is_file()

    def _validate_overrides(self) -> None:
        """A bad key in an override is an error now, not a "config error" row later."""
        for target, items in self.ov.items():
            if target in ("detect", "depth", "finetune"):
                for task in ((target,) if target != "finetune" else ("detect", "depth")):
                    load_config(task, self.scale, items)
            elif target == "collect_eval":
                load_config("collect_eval", self.scale, items)
            elif target == "pretrain":
                load_config("_pretrain", self.scale, items)
            elif target == "probe":
                load_config("probe", self.scale, items)
            elif self._config_exists(T.METHODS[target]):
                load_config(T.METHODS[target].config, self.scale, items)

    def _add(self, node: Node) -> Node:
        node.spec.setdefault("source", source_hash(node.kind))
        self.nodes.setdefault(node.name, node)
        return self.nodes[node.name]

    def _dir(self, kind: str, name: str, key: str) -> str:
        rest = name.split("/", 1)[1].replace("/", "-").replace("@", "-on-")
        return f"{kind}/{rest}-{key}"

    def method_status(self, name: str) -> str:
        """"ok", or why the method's runs cannot be made here."""
        if name in self._status:
            return self._status[name]
        m = T.METHODS[name]
        if not self._config_exists(m):
            st = f"not available: no config alp/configs/{m.config}.yaml yet"
        elif m.weights and m.weights not in self.weights:
            st = f"needs a weights file: --weights {m.weights}=PATH ({T.WEIGHTS[m.weights]})"
        elif m.frames_from and self.method_status(m.frames_from) != "ok":
            st = f"not available: needs the frames of {m.frames_from} ({self.method_status(m.frames_from)})"
        else:
            try:
                self._pretrain_config(m, 0)
                st = "ok"
            except ConfigError as e:
                st = f"config error: {e}"
        self._status[name] = st
        return st

    def representation_status(self, rep: str) -> str:
        if rep in T.FIXED_REPRESENTATIONS:
            w = T.FIXED_REPRESENTATIONS[rep][1]
            if w and w not in self.weights:
                st = f"needs a weights file: --weights {w}=PATH ({T.WEIGHTS[w]})"
                widths = {load_config(t, self.scale)["model"]["width"] for t in ("detect", "depth")}
                if widths != {1.0}:  # what torchvision's ImageNet weights fit
                    st += f"; this scale's backbones have width {', '.join(map(str, sorted(widths)))}, " \
                          "ImageNet weights exist for width 1.0"
                return st
            return "ok"
        return self.method_status(rep)

    # ---- nodes ------------------------------------------------------------------------
    def eval_node(self, split: str) -> Node:
        cfg = load_config("collect_eval", self.scale, self.ov.get("collect_eval", [])).to_dict()  # edited, hashed
        cfg["images_per_scene"] = cfg["images_per_scene"][split]  # the other split's count does not matter here
        key = make_key({"kind": "eval", "split": split, "config": cfg, "code": code_version("eval")})
        name = f"eval/{split}"
        return self._add(Node(name, "eval", key, (), self._dir("eval", name, key),
                              {"split": split, "scale": self.scale, "overrides": self.ov.get("collect_eval", [])}))

    def _pretrain_overrides(self, m: T.Method, seed: int) -> list[str]:
        extra = [*m.overrides, *self.ov.get("pretrain", []), *self.ov.get(m.name, []), f"seed={seed}"]
        if m.name in self._record_frames:
            extra.append("record_frames.enabled=true")
        return extra

    def _pretrain_config(self, m: T.Method, seed: int) -> dict:
        extra = self._pretrain_overrides(m, seed)
        if m.frames_from:
            extra.append(f"{T.FRAMES_KEY}=DIR")
        if m.weights:
            extra.append(f"{T.WEIGHTS_KEY}=PATH")
        return load_config(m.config, self.scale, extra).to_dict()  # a plain dict: stripped and hashed

    def pretrain_node(self, method: str, seed: int) -> Node:
        m = T.METHODS[method]
        name = f"pretrain/{method}/s{seed}"
        if name in self.nodes:
            return self.nodes[name]
        cfg = _strip(self._pretrain_config(m, seed), T.FRAMES_KEY, T.WEIGHTS_KEY, *SCHEDULING_KEYS)
        overrides = self._pretrain_overrides(m, seed)
        deps, inputs = [], {}
        if m.frames_from:
            src = self.pretrain_node(m.frames_from, seed)
            deps.append(src.name)
            inputs["frames"] = src.key
            overrides.append(f"{T.FRAMES_KEY}={self.cache / src.dir / 'run' / 'frames'}")
        if m.weights:
            inputs["weights"] = file_hash(self.weights[m.weights])
            overrides.append(f"{T.WEIGHTS_KEY}={self.weights[m.weights]}")
        key = make_key({"kind": "pretrain", "config": cfg, "inputs": inputs,
                        "code": code_version("pretrain")})
        return self._add(Node(name, "pretrain", key, tuple(deps), self._dir("pretrain", name, key),
                              {"method": method, "config": m.config, "scale": self.scale, "overrides": overrides,
                               "representation": m.representation, "keep_files": seed == 0,
                               "threads": learner_threads(cfg)}))

    def policy_node(self, method: str, seed: int) -> Node:
        pre = self.pretrain_node(method, seed)
        episodes, steps = POLICY_EPISODES[self.scale]
        name = f"policy/{method}/s{seed}"
        key = make_key({"kind": "policy", "pretrain": pre.key, "episodes": episodes, "max_steps": steps,
                        "code": code_version("policy")})
        return self._add(Node(name, "policy", key, (pre.name,), self._dir("policy", name, key),
                              {"method": method, "run": str(self.cache / pre.dir / "run"), "split": "test",
                               "episodes_per_scene": episodes, "max_steps": steps, "keep_files": seed == 0}))

    def finetune_node(self, task: str, rep: str, data: str, seed: int, table: T.Table | None = None) -> Node:
        """``table``: a table with fine-tune overrides of its own (``Table.finetune``) gets its own
        node, named ``...@DATA+TABLE``; the others share one fine-tune per (task, rep, data, seed)."""
        own = table is not None and bool(table.finetune)
        name = f"finetune/{task}/{rep}@{data}{'+' + table.id if own else ''}/s{seed}"
        if name in self.nodes:
            return self.nodes[name]
        overrides = [*self.ov.get("finetune", []), *self.ov.get(task, []), *(table.finetune if own else ()),
                     f"train.seed={seed}"]
        cfg = load_config(task, self.scale, overrides).to_dict()  # a plain dict: stripped and hashed
        cfg = _strip(cfg, "data", "init", "init_file")
        dnode = self.pretrain_node(data, seed)
        deps, inputs = [dnode.name], {"data": dnode.key}
        if rep in T.FIXED_REPRESENTATIONS:
            init, w, _ = T.FIXED_REPRESENTATIONS[rep]
            inputs["init"] = init
            if w:
                inputs["weights"] = file_hash(self.weights[w])
                overrides.append(f"init_file={self.weights[w]}")
        else:
            rnode = self.pretrain_node(rep, seed)
            deps.append(rnode.name)
            inputs["init"] = rnode.key
            init = str(self.cache / rnode.dir / "run" / "repr.pt")
        key = make_key({"kind": "finetune", "task": task, "config": cfg, "inputs": inputs,
                        "code": code_version("finetune")})
        return self._add(Node(name, "finetune", key, tuple(dict.fromkeys(deps)), self._dir("finetune", name, key),
                              {"task": task, "scale": self.scale, "overrides": overrides, "init": init,
                               "data": str(self.cache / dnode.dir / "run" / "dataset")}))

    def evaluate_node(self, task: str, rep: str, data: str, seed: int, split: str,
                      table: T.Table | None = None) -> Node:
        """``split`` "fit" scores the fine-tune on its own training data (not held out)."""
        ft = self.finetune_node(task, rep, data, seed, table)
        base = ft.name.split("/", 1)[1].rsplit("/", 1)[0]  # TASK/REP@DATA[+TABLE]
        name = f"evaluate/{base}/s{seed}/{split}"
        pictures = split == "test" and seed == 0  # the report shows seed 0's predictions
        if split == "fit":
            deps, eval_key, data_dir = (ft.name,), "fit", ft.spec["data"]
        else:
            ev = self.eval_node(split)
            deps, eval_key, data_dir = (ft.name, ev.name), ev.key, str(self.cache / ev.dir / "data")
        key = make_key({"kind": "evaluate", "finetune": ft.key, "eval": eval_key, "predictions": pictures,
                        "code": code_version("evaluate")})
        return self._add(Node(name, "evaluate", key, deps, self._dir("evaluate", name, key),
                              {"task": task, "split": split, "model": str(self.cache / ft.dir / "run"),
                               "data": data_dir, "predictions": pictures}))

    # ---- tables -----------------------------------------------------------------------
    def plan(self, table_ids: list[str], methods: set[str] | None = None) -> Plan:
        rows: dict[str, list[dict]] = {}
        used: set[str] = set()
        for tid in table_ids:
            t = T.TABLES[tid]
            rows[tid] = []
            for r in t.rows:
                if methods is not None and not {r.representation, r.data} <= methods:
                    continue
                st = self.representation_status(r.representation)
                if st == "ok":
                    st = self.method_status(r.data)
                    if st != "ok":
                        st = f"data: {st}"
                entry = {"label": r.label, "representation": r.representation, "data": r.data, "status": st,
                         "evaluate": {}}
                if st == "ok":
                    used.update(x for x in (r.representation, r.data) if x in T.METHODS)
                    for task in t.tasks:
                        for seed in range(self.seeds):
                            for split in t.splits:
                                n = self.evaluate_node(task, r.representation, r.data, seed, split, t)
                                entry["evaluate"][f"{task}/{split}/{seed}"] = n.name
                rows[tid].append(entry)
        mstat = {}
        for name in sorted(used):
            pre = [self.pretrain_node(name, s).name for s in range(self.seeds)]
            # Only methods that explore have a policy to evaluate (SimCLR and CPC learn
            # from another run's frames).
            pol = [self.policy_node(name, s).name for s in range(self.seeds)] \
                if not T.METHODS[name].frames_from else []
            mstat[name] = {"status": "ok", "label": T.METHODS[name].label, "pretrain": pre, "policy": pol}
        probes = []
        if any(T.TABLES[tid].probes for tid in table_ids):
            from alp.reproduce.probes import add_probe_nodes

            probes = add_probe_nodes(self, table_ids, methods)
        return Plan(self.scale, self.seeds, list(table_ids), self.nodes, rows, mstat, probes)


def plan_to_json(plan: Plan) -> dict:
    return {"scale": plan.scale, "seeds": plan.seeds, "tables": plan.tables, "rows": plan.rows,
            "methods": plan.methods, "probes": plan.probes, "nodes": {n: v.to_json() for n, v in plan.nodes.items()}}
