"""Scene sets: the protocol's train/test splits by name, or any ``wad:MAP`` list.

A list is written ``wad:MAP,wad:MAP,...``. An item without a WAD is a map of the item's
before it (the first: of Freedoom 2), so ``freedoom1:E1M1,E1M2`` names two maps of Freedoom 1
and ``MAP01,MAP02`` two of Freedoom 2. A WAD is a shipped name (``freedoom1``, ``freedoom2``)
or a path to a ``.wad`` file; a bare path (``/path/x.wad``, no ``:MAP``) means every map in
it. Each map may appear once: a list that names one twice is refused (a map listed twice
would be collected, or explored, twice as often, which no protocol asks for).
"""
from __future__ import annotations

import dataclasses
import os
from collections.abc import Sequence
from functools import lru_cache

from alp.errors import UserError
from alp.protocol import DEFAULT_WAD, SPLITS, TEST_MAPS, TRAIN_MAPS  # noqa: F401 - the protocol's lists


@dataclasses.dataclass(frozen=True)
class SceneSpec:
    """One map: ``name`` is "wad:MAP"; ``wad_path`` the file; ``iwad`` whether it is a base game."""

    name: str
    wad_path: str
    map: str
    iwad: bool


def _vizdoom_dir() -> str:
    import vizdoom

    return os.path.dirname(vizdoom.__file__)


@lru_cache(maxsize=None)
def wad_maps(path: str) -> tuple[str, ...]:
    """Map lump names (MAPxx or ExMy) in a WAD, read from its directory."""
    import re
    import struct

    try:
        with open(path, "rb") as f:
            magic, n, off = struct.unpack("<4sii", f.read(12))
            if magic not in (b"IWAD", b"PWAD"):
                raise UserError(f"{path} is not a WAD file (magic {magic!r})")
            f.seek(off)
            names = [f.read(16)[8:].rstrip(b"\0").decode("ascii", "replace") for _ in range(n)]
    except (OSError, struct.error) as e:
        raise UserError(f"cannot read WAD {path}: {e}") from None
    return tuple(nm for nm in names if re.fullmatch(r"MAP\d\d|E\dM\d", nm))


def _wad_path(wad: str) -> tuple[str, bool]:
    shipped = {p[:-4]: os.path.join(_vizdoom_dir(), p) for p in os.listdir(_vizdoom_dir()) if p.endswith(".wad")}
    if wad in shipped:
        return shipped[wad], True
    if os.path.isfile(wad):
        return os.path.abspath(wad), False
    raise UserError(f"unknown WAD {wad!r}; valid: {', '.join(sorted(shipped))} or a path to a .wad file")


def resolve_scene(scene: str) -> SceneSpec:
    """``"freedoom2:MAP01"`` or ``"MAP01"`` (Freedoom 2) -> SceneSpec; one-line error if unknown."""
    wad, _, m = scene.rpartition(":")
    wad = wad or DEFAULT_WAD
    path, iwad = _wad_path(wad)
    maps = wad_maps(path)
    if m.upper() not in maps:
        raise UserError(f"unknown map {m!r} in {wad}; valid: {', '.join(maps)}")
    name = f"{wad}:{m.upper()}" if iwad else f"{path}:{m.upper()}"
    return SceneSpec(name=name, wad_path=path, map=m.upper(), iwad=iwad)


def _expand(items: list[str]) -> list[str]:
    """``wad:MAP`` items with their WAD written out (an item without one takes the previous
    item's), a bare WAD path replaced by all its maps."""
    out, wad = [], DEFAULT_WAD
    for item in items:
        item = item.strip()
        w, sep, m = item.rpartition(":")
        if not sep and (os.path.isfile(item) or item.lower().endswith(".wad")):  # a bare WAD path
            if not os.path.isfile(item):
                raise UserError(f"WAD file {item} does not exist; valid: a path to a .wad file (all its maps) "
                                f"or PATH:MAP such as {item}:MAP01")
            maps = wad_maps(os.path.abspath(item))
            if not maps:
                raise UserError(f"{item} holds no map (no MAPxx or ExMy lump); valid: a WAD with maps")
            out += [f"{item}:{mp}" for mp in maps]
            wad = item
            continue
        wad = w or wad
        out.append(f"{wad}:{m}")
    return out


def resolve_scenes(scenes: str | list[str]) -> list[SceneSpec]:
    """A split name (``train``, ``test``), a comma-separated string, or a list of scenes
    (module docstring: an item without a WAD, a bare WAD path, duplicates)."""
    if isinstance(scenes, str):
        if scenes in SPLITS:
            scenes = SPLITS[scenes]
        else:
            scenes = [s for s in scenes.split(",") if s.strip()]
    if not scenes:
        raise UserError(f"empty scene set; valid: {', '.join(SPLITS)} or a list of wad:MAP")
    specs = [resolve_scene(s) for s in _expand(list(scenes))]
    seen: set[str] = set()
    for spec in specs:
        if spec.name in seen:
            raise UserError(f"scene {spec.name} is listed twice; valid: each map once "
                            f"({', '.join(dict.fromkeys(s.name for s in specs))})")
        seen.add(spec.name)
    return specs


def scene_list(scenes: str | Sequence[str]) -> list[str]:
    """The scene names a ``--scenes`` value stands for, unresolved: a split's maps, or the items
    of a comma-separated string or of a list."""
    if isinstance(scenes, str):
        return list(SPLITS[scenes]) if scenes in SPLITS else [s for s in scenes.split(",") if s]
    return list(scenes)


def scene_label(scenes: str | Sequence[str], max_chars: int = 40) -> str:
    """A short name of a scene set for progress bars, summary lines and picture titles.

    A split's name (``"train"``; also for a list of exactly that split's maps); the list itself
    when it is at most ``max_chars`` long (``"MAP01,MAP03"``); else its count (``"36 scenes"``).
    The full list belongs in a result's JSON (e.g. ``scenes``), not on the terminal: a label
    printed at every refresh of a progress bar must not hold 36 map names.
    """
    if isinstance(scenes, str) and scenes in SPLITS:
        return scenes
    items = scene_list(scenes)

    def canonical(s: str) -> str:  # "MAP01" and "freedoom2:map01" name the same map
        wad, _, m = s.rpartition(":")
        return f"{wad or DEFAULT_WAD}:{m.upper()}"

    for name, maps in SPLITS.items():
        if [canonical(s) for s in items] == maps:
            return name
    text = ",".join(items)
    if len(text) <= max_chars:
        return text
    return f"{len(items)} scene{'s' if len(items) != 1 else ''}"
