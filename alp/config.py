"""YAML configs with scales and ``key=value`` overrides.

A config is a nested mapping stored in ``alp/configs/NAME.yaml``. It may hold a
top-level ``scales:`` section, ``{smoke: {...}, cpu: {...}, paper: {...}}``, whose
entries are overlaid on the rest: a scale is only a set of values over the same code.
Overrides use dotted keys (``env.resolution=256x192``) and YAML values. Every key,
in a scale or an override, must already exist in the base config: an unknown key
is an error that lists the valid keys at that level, so a typo never runs silently.
"""
from __future__ import annotations

import copy
import os
from pathlib import Path
from typing import Any, Iterable

import yaml

from alp.errors import UserError

CONFIG_DIR = Path(__file__).parent / "configs"
SCALES = ("smoke", "cpu", "paper")


class ConfigError(UserError):
    """A bad config name, key or value; the message is one line."""


def available_configs() -> list[str]:
    return sorted(p.stem for p in CONFIG_DIR.glob("*.yaml") if not p.stem.startswith("_"))


def _read_yaml(path: Path) -> dict:
    try:
        with open(path) as f:
            data = yaml.safe_load(f) or {}
    except yaml.YAMLError as e:
        raise ConfigError(f"config {path} is not valid YAML: {str(e).splitlines()[0]}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"config {path} must be a mapping at top level, got {type(data).__name__}")
    return data


def _load_raw(name_or_path: str) -> dict:
    path = Path(name_or_path)
    if not path.suffix:
        path = CONFIG_DIR / f"{name_or_path}.yaml"
    if not path.exists():
        raise ConfigError(
            f"unknown config {name_or_path!r}; valid: {', '.join(available_configs())} or a path to a .yaml file")
    data = _read_yaml(path)
    # `base: other` inherits another config, so method configs stay small.
    base = data.pop("base", None)
    if base is not None:
        parent = _load_raw(str(base))
        parent_scales = parent.pop("scales", {})
        child_scales = data.pop("scales", {})
        merged = merge(parent, data, path=str(path), strict=False)
        scales = copy.deepcopy(parent_scales)
        for s, vals in child_scales.items():
            scales[s] = merge(scales.get(s, {}), vals, strict=False)
        if scales:
            merged["scales"] = scales
        return merged
    return data


def merge(base: dict, update: dict, path: str = "", strict: bool = True) -> dict:
    """Return ``base`` updated recursively by ``update``; with ``strict``, keys must exist."""
    out = copy.deepcopy(base)
    for key, val in update.items():
        where = f"{path}.{key}" if path else key
        if strict and key not in out:
            raise ConfigError(f"unknown config key {where!r}; valid keys here: {', '.join(sorted(out)) or '(none)'}")
        if isinstance(val, dict) and isinstance(out.get(key), dict):
            out[key] = merge(out[key], val, where, strict)
        else:
            out[key] = copy.deepcopy(val)
    return out


def parse_overrides(items: Iterable[str]) -> dict:
    """``["a.b=3", "c=[1,2]"]`` -> ``{"a": {"b": 3}, "c": [1, 2]}`` (values parsed as YAML)."""
    out: dict = {}
    for item in items:
        if "=" not in item:
            raise ConfigError(f"override {item!r} must look like key=value (e.g. ppo.lr=1e-4)")
        key, raw = item.split("=", 1)
        try:
            val = yaml.safe_load(raw) if raw != "" else ""
        except yaml.YAMLError:
            val = raw
        if isinstance(val, str):
            # YAML 1.1 reads "1e-4" as a string; users mean a number.
            try:
                val = float(val)
            except ValueError:
                pass
        node = out
        parts = key.strip().split(".")
        for p in parts[:-1]:
            node = node.setdefault(p, {})
        node[parts[-1]] = val
    return out


def _check_types(base: dict, update: dict, path: str = "") -> None:
    """Coerce or refuse override values whose type does not fit the base value's.

    Only numbers and booleans are checked (other keys, such as ``ppo.normalize_rewards``,
    legitimately take several types), and null passes: an int key takes whole numbers (``1e6`` becomes
    1000000, ``1.5`` is refused), a float key any number, a bool key true or false.
    Edits ``update`` in place.
    """
    for key, val in update.items():
        where = f"{path}.{key}" if path else key
        old = base.get(key) if isinstance(base, dict) else None
        if isinstance(val, dict):
            if isinstance(old, dict):
                _check_types(old, val, where)
            continue
        if val is None:  # null: "none" where a key allows it (e.g. train.val_max_images); checked at use
            continue
        is_num = isinstance(val, (int, float)) and not isinstance(val, bool)
        if isinstance(old, bool):
            if not isinstance(val, bool):
                raise ConfigError(f"{where}={val!r}; valid: true or false")
        elif isinstance(old, int):
            if not is_num or not float(val).is_integer():
                raise ConfigError(f"{where}={val!r}; valid: an integer (default {old})")
            update[key] = int(val)
        elif isinstance(old, float):
            if not is_num:
                raise ConfigError(f"{where}={val!r}; valid: a number (default {old:g})")
            update[key] = float(val)


def load_config(name_or_path: str, scale: str | None = None, overrides: Iterable[str] = ()) -> dict:
    """Resolve a config: base values, then the scale's, then the overrides.

    Returns a plain nested dict with ``name`` and ``scale`` filled in.
    """
    raw = _load_raw(name_or_path)
    scales = raw.pop("scales", {}) or {}
    cfg = raw
    if scale is not None:
        if scale not in SCALES:
            raise ConfigError(f"unknown scale {scale!r}; valid: {', '.join(SCALES)}")
        cfg = merge(cfg, scales.get(scale, {}) or {}, path=f"scales.{scale}")
    over = parse_overrides(overrides)
    _check_types(cfg, over)
    cfg = merge(cfg, over)
    cfg["name"] = cfg.get("name") or Path(name_or_path).stem
    cfg["scale"] = scale
    return cfg


def save_config(cfg: dict, path: str | os.PathLike) -> None:
    """Write the resolved config atomically as YAML."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    with open(tmp, "w") as f:
        yaml.safe_dump(cfg, f, sort_keys=False)
    os.replace(tmp, path)


def get(cfg: dict, dotted: str, default: Any = None) -> Any:
    node: Any = cfg
    for p in dotted.split("."):
        if not isinstance(node, dict) or p not in node:
            return default
        node = node[p]
    return node
