"""YAML configs with scales and ``key=value`` overrides.

A config is a nested mapping stored in ``alp/configs/NAME.yaml``. It may hold a
top-level ``scales:`` section, ``{smoke: {...}, cpu: {...}, paper: {...}}``, whose
entries are overlaid on the rest: a scale is only a set of values over the same code.
Overrides use dotted keys (``env.resolution=256x192``) and YAML values. Every key,
in a scale or an override, must already exist in the base config: an unknown key
is an error that lists the valid keys at that level, so a typo never runs silently.

``base: other`` inherits another config. Precedence, lowest first: parent base < parent
scale < child base < child scale < overrides (see ``_resolve``).

The resolved config is then checked against its typed schema (``alp.config_schema``,
pydantic models): every key's type, range or choices, and the rules between keys
(``idm.k < ppo.num_steps``, ``env_groups`` divides ``num_envs``, ...). A bad value fails at
load in one line: ``ppo.lr='abc'; valid: a number >= 0 (default 0.00025)``.

What ``load_config`` returns is that validated model, and the code reads it by attribute
(``cfg.ppo.lr``, ``PPO.from_config(cfg.ppo)``), each value already of its type. It is turned
into a plain dict (``to_dict``, the keys the config sets) only where a dict is needed: the saved
``config.yaml`` (which loads back the same), the cache keys, checkpoints and other processes.
A new key is a field of its section in ``alp.config_schema`` plus its value in the YAML base.
"""
from __future__ import annotations

import copy
import os
import re
from pathlib import Path
from typing import Any, Iterable

import yaml

from alp.errors import UserError
from alp.protocol import SCALES  # noqa: F401  (re-exported: the protocol's scales live in one place)

CONFIG_DIR = Path(__file__).parent / "configs"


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


def _config_path(name_or_path: str, relative_to: Path | None = None) -> Path:
    path = Path(name_or_path)
    if not path.suffix:
        return CONFIG_DIR / f"{name_or_path}.yaml"
    if relative_to is not None and not path.is_absolute() and (relative_to / path).exists():
        return relative_to / path  # `base: other.yaml` beside the child
    return path


def _resolve(name_or_path: str, scale: str | None, relative_to: Path | None = None,
             chain: tuple[Path, ...] = ()) -> dict:
    """One config with its ancestors, at ``scale``, lowest precedence first:
    parent base < parent scale < child base < child scale.

    So a child's own top-level value beats its parent's scale value (``ppo_sf``'s encoder
    holds at every scale), and a child's scale block beats both. A scale says how big the
    budget is; a child says what the method is: where they disagree, the child knows better.
    """
    path = _config_path(name_or_path, relative_to)
    if not path.exists():
        raise ConfigError(
            f"unknown config {name_or_path!r}; valid: {', '.join(available_configs())} or a path to a .yaml file")
    if path.resolve() in chain:
        raise ConfigError(f"config {path} inherits itself (base: chain {' -> '.join(p.stem for p in chain)})")
    data = _read_yaml(path)
    base = data.pop("base", None)
    scales = data.pop("scales", None) or {}
    if not isinstance(scales, dict) or set(scales) - set(SCALES):
        bad = sorted(set(scales) - set(SCALES)) if isinstance(scales, dict) else scales
        raise ConfigError(f"config {path}: scales {bad!r}; valid: a mapping with keys {', '.join(SCALES)}")
    if base is not None:
        parent = _resolve(str(base), scale, path.parent, (*chain, path.resolve()))
        data = merge(parent, data, strict=False)  # a child may add keys (e.g. contrastive:)
    if scale is not None:
        try:
            data = merge(data, scales.get(scale) or {}, path=f"scales.{scale}", optional=_optional_keys(data))
        except ConfigError as e:
            raise ConfigError(f"config {path.name}: {e}") from None
    return data


def to_dict(cfg) -> dict:
    """``cfg`` as a plain nested dict: a typed config's ``to_dict()`` (the keys it sets), a dict
    as it is. For what needs plain data: YAML, json cache keys, pickles, other processes."""
    return cfg.to_dict() if hasattr(cfg, "to_dict") else cfg


def typed(cfg):
    """``cfg`` as its typed model: a typed config as it is, a dict (a checkpoint's config, one
    built in code) checked against its schema (:func:`check_config`, a one-line error)."""
    from alp.config_schema import Section

    return cfg if isinstance(cfg, Section) else check_config(cfg)


def merge(base: dict, update: dict, path: str = "", strict: bool = True, optional: frozenset = frozenset(),
          _rel: str = "") -> dict:
    """Return ``base`` updated recursively by ``update`` (typed configs are read as their
    ``to_dict``), as a new plain dict; with ``strict``, keys must exist, or be
    among ``optional`` (dotted paths from the root of ``base``: keys the schema knows but a
    shipped config leaves unset, such as ``log.snapshot_frames``)."""
    out = copy.deepcopy(to_dict(base))
    update = to_dict(update)
    for key, val in update.items():
        where = f"{path}.{key}" if path else key
        rel = f"{_rel}.{key}" if _rel else key
        if strict and key not in out and rel not in optional:
            raise ConfigError(f"unknown config key {where!r}; valid keys here: {', '.join(sorted(out)) or '(none)'}")
        if isinstance(val, dict) and isinstance(out.get(key), dict):
            out[key] = merge(out[key], val, where, strict, optional, rel)
        else:
            out[key] = copy.deepcopy(val)
    return out


_DECIMAL_INT = re.compile(r"[-+]?(0|[1-9][0-9_]*)")
_LEADING_ZEROS = re.compile(r"[-+]?0[0-9_]+")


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
        if isinstance(val, int) and not isinstance(val, bool) and not _DECIMAL_INT.fullmatch(raw.strip()):
            # YAML 1.1 reads 0x0 as hex (0), 017 as octal (15), 1:30 as base 60 (90): keep what
            # was typed (env.resolution=0x0 is then refused as "0x0", not as 0), decimals as such.
            val = int(raw.strip().replace("_", ""), 10) if _LEADING_ZEROS.fullmatch(raw.strip()) else raw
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


def load_config(name_or_path: str, scale: str | None = None, overrides: Iterable[str] = ()):
    """Resolve a config: its ancestors' and its own values at ``scale`` (see ``_resolve``),
    then the overrides; then check every key's type and the rules between keys.

    Returns the validated model of its schema (``alp.config_schema``: ``Pretrain``, ``Detect``,
    ...), read by attribute (``cfg.ppo.lr``), with ``name`` and ``scale`` filled in; its
    ``to_dict()`` is the plain nested dict. Raises a one-line ConfigError for any bad key or value.
    """
    if scale is not None and scale not in SCALES:
        raise ConfigError(f"unknown scale {scale!r}; valid: {', '.join(SCALES)}")
    cfg = _resolve(name_or_path, scale)
    before = copy.deepcopy(cfg)
    # not strict: the schema rejects an unknown key with the same message, and it also knows the
    # optional keys a shipped config leaves out (reward.views, reward.momentum, ...)
    cfg = merge(cfg, parse_overrides(overrides), strict=False)
    cfg["name"] = cfg.get("name") or Path(name_or_path).stem
    cfg["scale"] = scale if scale is not None else cfg.get("scale")  # a saved config.yaml keeps its scale
    return check_config(cfg, defaults=before)


def _optional_keys(cfg: dict) -> frozenset:
    """Dotted paths of the keys that ``cfg``'s schema declares optional (default unset), which
    a scale block may set although the config it overlays leaves them out."""
    from alp.config_schema import optional_keys, schema_for

    schema = schema_for(cfg)
    return optional_keys(schema) if schema is not None else frozenset()


def add_reward_type(name: str) -> None:
    """Let ``reward.type`` take ``name`` from now on (``alp.rl.rewards.register_reward`` calls it)."""
    from alp.config_schema import REWARD_TYPES

    if name not in REWARD_TYPES:
        REWARD_TYPES.append(name)


def check_config(cfg: dict, defaults: dict | None = None):
    """``cfg`` (a dict, or a typed config read as its ``to_dict``) checked against its schema
    (alp.config_schema), as a new validated model with each value of its key's type (``1e6`` ->
    1000000 for an integer key, ``1`` -> 1.0 for a number).

    For a config resolved some other way (e.g. a saved run's config with new overrides).
    ``defaults``: the config before the overrides, quoted in the message of a bad value.
    """
    from pydantic import ValidationError

    from alp.config_schema import schema_for

    cfg = _plain(cfg)
    schema = schema_for(cfg)
    if schema is None:
        raise ConfigError(f"config {cfg.get('name')!r}: cannot tell its kind from its keys ({', '.join(sorted(cfg))}); "
                          f"valid: one that inherits a shipped config (base: _pretrain, _ssl, collect_eval, detect "
                          f"or depth)")
    try:
        model = schema.model_validate(cfg)
    except ValidationError as e:
        raise ConfigError(_one_line(e, schema, to_dict(defaults) or {})) from None
    return model


def _plain(cfg) -> dict:
    """``cfg`` with every typed section in it (also one held in a dict) as its plain dict, so that
    the schema validates all of it again (pydantic keeps a model instance as it is)."""
    cfg = to_dict(cfg)
    if isinstance(cfg, dict):
        return {k: _plain(v) for k, v in cfg.items()}
    return cfg


def _one_line(err, schema, defaults: dict) -> str:
    """The first problem of a pydantic ValidationError as ``key=value; valid: ...``."""
    errors = err.errors()
    e = errors[0]
    where = ".".join(str(p) for p in e["loc"])
    more = f" (and {len(errors) - 1} more problem{'s' if len(errors) > 2 else ''})" if len(errors) > 1 else ""
    kind, ctx = e["type"], e.get("ctx") or {}
    if kind == "alp_rule":
        return ctx["rule"] + more
    if kind == "extra_forbidden":
        return (f"unknown config key {where!r}; valid keys here: "
                f"{', '.join(sorted(_fields_at(schema, e['loc'][:-1]))) or '(none)'}{more}")
    if kind == "missing":
        return f"config lacks key {where!r} (its schema: alp.config_schema.{schema.__name__}){more}"
    valid = ctx["valid"] if kind == "alp_value" else e["msg"]
    default = get(defaults, where, _MISSING) if where else _MISSING
    hint = f" (default {default!r})" if default is not _MISSING and default != e["input"] else ""
    return f"{where}={e['input']!r}; valid: {valid}{hint}{more}"


_MISSING = object()


def _fields_at(schema, loc) -> list[str]:
    """Field names of the section at ``loc`` in ``schema`` (for the unknown-key message)."""
    import typing

    model = schema
    for part in loc:
        field = model.model_fields.get(part)
        if field is None:
            return []
        ann = field.annotation
        args = [a for a in typing.get_args(ann) if isinstance(a, type)] or [ann]
        model = next((a for a in args if isinstance(a, type) and hasattr(a, "model_fields")), None)
        if model is None:
            return []
    return list(model.model_fields)


def save_config(cfg, path: str | os.PathLike) -> None:
    """Write the resolved config (typed or a dict) atomically as YAML."""
    from alp.fileio import atomic_write_text

    atomic_write_text(path, yaml.safe_dump(to_dict(cfg), sort_keys=False), mkdir=True)


def get(cfg: dict, dotted: str, default: Any = None) -> Any:
    """The value at ``dotted`` (``"ppo.lr"``) of a config, typed or a dict; ``default`` if unset."""
    node: Any = to_dict(cfg)
    for p in dotted.split("."):
        if not isinstance(node, dict) or p not in node:
            return default
        node = node[p]
    return node
