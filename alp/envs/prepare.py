"""Prepared maps (protocol v2): a static copy of each map that the agent can walk through.

The agent has no "use" action and never crosses trigger lines (its forward steps are
teleports, see ``doom_env.py``), so a map as shipped keeps most of its rooms behind
closed doors, lowered lifts and unbuilt stairs. Before a map is first used, alp writes a
prepared copy of it, which the engine, the geometry and the reachability all load:

* **doors** stand open for good: every sector that a door special opens (manual doors act
  on the line's back sector, tagged ones on the sectors with the line's tag, locked ones
  included) gets Doom's open height, the lowest neighbouring ceiling minus 4, and the
  special is cleared, so nothing closes it again. Ceilings that special 40 raises stand
  at the highest neighbouring ceiling;
* **stairs** (specials 7, 8, 100, 127) are built, step by step as Doom builds them;
* **lifts and floor movers** cannot be static, so their sectors are written down as
  *multi-height*: the agent may stand in them at the floor as shipped or at the height
  the special moves them to (a lift's lowest neighbouring floor, a raised floor's next
  higher floor...). ``geometry.py`` uses these heights for reach and for forward steps;
  the engine renders the floor as shipped;
* **teleport lines** (39, 97) are written down with their destination (the teleport
  thing in the tagged sector): a forward step that crosses one from its front side moves
  the agent there, as the engine would;
* **monsters**: the protocol's zombies and imps stay (the engine freezes them each
  episode, see ``vizdoom_game.py``); every other monster class is removed.

The copy is cached under a key of the source WAD's SHA-1, the preparation version and the
obstacles handled (``$ALP_CACHE/prepared``, default ``~/.cache/alp``). The WAD is read and written with omgifol (PyPI), so
no lump codec is written here; the nodes, blockmap and reject lumps are kept as they are,
which is valid because only heights, specials and things change, never a line or vertex.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import os
from functools import lru_cache
from pathlib import Path

from alp.envs.scenes import SceneSpec, resolve_scene
from alp.errors import UserError
from alp.fileio import atomic_path

PREPARE_VERSION = 4
OBSTACLES = ("doors", "stairs", "movers", "teleports")

# ---- Doom line specials (vanilla numbering) ------------------------------------------
# Manual doors open the sector behind the line (its back side).
MANUAL_DOORS = {1, 26, 27, 28, 31, 32, 33, 34, 117, 118}
# Tagged doors that open (W/S/G, normal, blazing and locked kinds).
TAGGED_DOORS_OPEN = {2, 4, 29, 46, 61, 63, 86, 90, 99, 103, 105, 106, 108, 109, 111, 112, 114, 115,
                     133, 134, 135, 136, 137}
# Tagged doors that close (or close, then reopen): their sectors start open and stay so.
TAGGED_DOORS_CLOSE = {3, 16, 42, 50, 75, 76, 107, 110, 113, 116}
CEILING_RAISE_TO_HIGHEST = {40}
STAIRS = {7: 8, 8: 8, 100: 16, 127: 16}  # special -> step height
TELEPORTS = {39, 97}  # monster-only teleports (125, 126) are left alone
# Floor movers, by where the floor goes (tagged sectors).
LIFTS = {10, 21, 62, 88, 120, 121, 122, 123}                     # lowest neighbour floor and back
PERPETUAL_LIFTS = {53, 87}                                       # between lowest and highest neighbour floor
LOWER_TO_LOWEST = {23, 37, 38, 60, 82, 84}
LOWER_TO_HIGHEST = {19, 45, 83, 102}
LOWER_TO_HIGHEST_PLUS_8 = {36, 70, 71, 98}
RAISE_TO_NEXT_HIGHER = {18, 20, 22, 47, 68, 69, 95, 119, 128, 129, 130, 131, 132}
RAISE_BY = {14: 32.0, 66: 32.0, 15: 24.0, 67: 24.0, 58: 24.0, 92: 24.0, 59: 24.0, 93: 24.0, 140: 512.0}
RAISE_TO_LOWEST_CEILING = {5: 0.0, 24: 0.0, 64: 0.0, 91: 0.0, 101: 0.0, 55: 8.0, 56: 8.0, 65: 8.0, 94: 8.0}
FLOOR_MOVERS = (LIFTS | PERPETUAL_LIFTS | LOWER_TO_LOWEST | LOWER_TO_HIGHEST | LOWER_TO_HIGHEST_PLUS_8
                | RAISE_TO_NEXT_HIGHER | set(RAISE_BY) | set(RAISE_TO_LOWEST_CEILING))
PLAYER_HEIGHT = 56.0

# ---- things --------------------------------------------------------------------------
TELEPORT_DEST = 14
# The protocol's monster categories (Doom editor numbers): Zombieman, ShotgunGuy,
# ChaingunGuy, DoomImp.
KEPT_MONSTERS = {3004, 9, 65, 3001}
# Every other monster class of Doom II (and the boss spawner, which spawns monsters).
REMOVED_MONSTERS = {3002, 58, 3006, 3005, 69, 3003, 68, 71, 66, 67, 64, 7, 16, 84, 72, 88, 89}


def prepared_dir() -> Path:
    d = Path(os.environ.get("ALP_CACHE", Path.home() / ".cache" / "alp")) / "prepared"
    d.mkdir(parents=True, exist_ok=True)
    return d


@lru_cache(maxsize=None)
def _file_sha1(path: str, size: int, mtime: float) -> str:
    h = hashlib.sha1()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def wad_sha1(path: str) -> str:
    st = os.stat(path)
    return _file_sha1(path, st.st_size, st.st_mtime)


@dataclasses.dataclass(frozen=True)
class PreparedMap:
    """A prepared map on disk: ``wad`` holds the prepared maps of its source WAD (plus, for
    a PWAD source, the source's other lumps); ``info`` is what the geometry needs besides the engine's view
    (``movers``: {sector index: [floor heights]}, ``teleports``: [[x1, y1, x2, y2, x, y,
    angle]], map units and degrees) and what ``alp scenes stats`` reports (``counts``)."""

    scene: str
    wad: Path
    key: str
    obstacles: tuple[str, ...]
    info: dict


def _neighbours(ed) -> tuple[list[set[int]], list[tuple[int, int, int]]]:
    """Per sector, its neighbour sectors; and the two-sided lines as (index, front, back)."""
    n = len(ed.sectors)
    nb: list[set[int]] = [set() for _ in range(n)]
    two = []
    for i, ln in enumerate(ed.linedefs):
        if ln.back == 0xFFFF or ln.front == 0xFFFF:
            continue
        f, b = ed.sidedefs[ln.front].sector, ed.sidedefs[ln.back].sector
        if f != b:
            nb[f].add(b)
            nb[b].add(f)
        two.append((i, f, b))
    return nb, two


def _sector_at(ed, points: list[tuple[float, float]]) -> list[int]:
    """Sector index of each point, by the same even-odd rule as ``MapGeometry.sector_at``."""
    import numpy as np

    from alp.envs.geometry import MapGeometry

    sec_lines = []
    for ln in ed.linedefs:
        a, b = ed.vertexes[ln.vx_a], ed.vertexes[ln.vx_b]
        for side in (ln.front, ln.back):
            if side != 0xFFFF:
                sec_lines.append((ed.sidedefs[side].sector, a.x, a.y, b.x, b.y))
    n = len(ed.sectors)
    geo = MapGeometry(scene="", floors=np.zeros(n), ceilings=np.zeros(n), seg=np.zeros((0, 4)), front=np.zeros(0),
                      back=np.zeros(0), blocking=np.zeros(0, bool), sec_lines=np.array(sec_lines, np.float64),
                      start=(0.0, 0.0, 0.0), objects=[])
    pts = np.array(points, dtype=np.float64).reshape(-1, 2)
    return geo.sector_at(pts[:, 0], pts[:, 1]).tolist()


def _tagged(ed, tag: int) -> list[int]:
    return [i for i, s in enumerate(ed.sectors) if tag and s.tag == tag]


def _open_doors(ed, nb, counts) -> list[int]:
    opened: set[int] = set()
    for ln in ed.linedefs:
        a = ln.action
        targets: list[int] = []
        if a in MANUAL_DOORS and ln.back != 0xFFFF:
            targets = [ed.sidedefs[ln.back].sector]
        elif a in TAGGED_DOORS_OPEN:
            targets = _tagged(ed, ln.tag)
        elif a in TAGGED_DOORS_CLOSE:
            ln.action = 0  # its sectors start open; nothing may close them
            continue
        elif a in CEILING_RAISE_TO_HIGHEST:
            for s in _tagged(ed, ln.tag):
                if nb[s]:
                    ed.sectors[s].z_ceil = max(ed.sectors[s].z_ceil, max(ed.sectors[t].z_ceil for t in nb[s]))
            ln.action = 0
            continue
        else:
            continue
        for s in targets:
            sec = ed.sectors[s]
            if s not in opened and nb[s]:
                # Doom's door top: the lowest neighbouring ceiling minus 4.
                top = min(ed.sectors[t].z_ceil for t in nb[s]) - 4
                sec.z_ceil = max(sec.z_ceil, top)
                opened.add(s)
        ln.action = 0
    counts["doors"] = len(opened)
    return sorted(opened)


def _build_stairs(ed, counts) -> None:
    """Doom's EV_BuildStairs, run to completion: each step rises by ``size`` over the
    last, following two-sided lines whose front is the current step and whose back has
    the same floor texture."""
    built = 0
    lines_of: dict[int, list] = {}
    for ln in ed.linedefs:
        if ln.back != 0xFFFF and ln.front != 0xFFFF:
            lines_of.setdefault(ed.sidedefs[ln.front].sector, []).append(ln)
    moved: set[int] = set()
    for ln in ed.linedefs:
        if ln.action not in STAIRS:
            continue
        size = STAIRS[ln.action]
        for s in _tagged(ed, ln.tag):
            if s in moved:
                continue
            sec = ed.sectors[s]
            texture, height = sec.tx_floor, sec.z_floor + size
            sec.z_floor = height
            moved.add(s)
            built += 1
            while True:
                nxt = None
                for l2 in lines_of.get(s, []):
                    t = ed.sidedefs[l2.back].sector
                    if ed.sectors[t].tx_floor != texture:
                        continue
                    height += size
                    if t in moved:
                        continue
                    nxt = t
                    break
                if nxt is None:
                    break
                s = nxt
                ed.sectors[s].z_floor = height
                moved.add(s)
                built += 1
        ln.action = 0
    counts["stairs"] = built


def _mover_heights(ed, nb, counts) -> dict[int, list[float]]:
    """{sector: [floor heights it can stand at]} for sectors that floor specials move."""
    heights: dict[int, set[float]] = {}
    for ln in ed.linedefs:
        a = ln.action
        if a not in FLOOR_MOVERS:
            continue
        for s in _tagged(ed, ln.tag):
            sec = ed.sectors[s]
            own = float(sec.z_floor)
            floors = sorted(float(ed.sectors[t].z_floor) for t in nb[s]) or [own]
            if a in LIFTS or a in LOWER_TO_LOWEST:
                new = [min(floors[0], own)]
            elif a in PERPETUAL_LIFTS:
                new = [min(floors[0], own), max(floors[-1], own)]
            elif a in LOWER_TO_HIGHEST:
                new = [floors[-1]]
            elif a in LOWER_TO_HIGHEST_PLUS_8:
                new = [floors[-1] + 8.0]
            elif a in RAISE_TO_NEXT_HIGHER:
                new = [f for f in floors if f > own][:1]
            elif a in RAISE_BY:
                new = [own + RAISE_BY[a]]
            else:  # raise to the lowest neighbouring ceiling (minus 8 for the crushing kind)
                ceil = min([float(ed.sectors[t].z_ceil) for t in nb[s]] + [float(sec.z_ceil)])
                new = [ceil - RAISE_TO_LOWEST_CEILING[a]]
            # A height the player could not stand at (no headroom) adds nothing.
            new = [h for h in new if float(sec.z_ceil) - h >= PLAYER_HEIGHT]
            heights.setdefault(s, {own}).update(new)
    out = {s: sorted(h) for s, h in heights.items() if len(h) > 1}
    counts["movers"] = len(out)
    return out


def _teleports(ed, counts) -> list[list[float]]:
    """[[x1, y1, x2, y2, dest_x, dest_y, dest_angle]] for player teleport lines."""
    dests = [(t.x, t.y, t.angle) for t in ed.things if t.type == TELEPORT_DEST]
    if not dests:
        counts["teleports"] = 0
        return []
    dest_sec = _sector_at(ed, [(x, y) for x, y, _ in dests])
    out = []
    for ln in ed.linedefs:
        if ln.action not in TELEPORTS:
            continue
        tagged = set(_tagged(ed, ln.tag))
        # Doom takes the first teleport thing found in a tagged sector.
        d = next((dests[i] for i, s in enumerate(dest_sec) if s in tagged), None)
        if d is None:
            continue
        a, b = ed.vertexes[ln.vx_a], ed.vertexes[ln.vx_b]
        out.append([float(a.x), float(a.y), float(b.x), float(b.y), float(d[0]), float(d[1]), float(d[2])])
    counts["teleports"] = len(out)
    return out


def _filter_things(ed, counts) -> None:
    keep, removed = [], 0
    for t in ed.things:
        if t.type in REMOVED_MONSTERS:
            removed += 1
        else:
            keep.append(t)
    ed.things = keep
    counts["monsters_removed"] = removed


def _prepare_map(ed, obstacles: tuple[str, ...]) -> dict:
    """Prepare one map in place (an omgifol MapEditor); return its info for the geometry."""
    nb, _ = _neighbours(ed)
    counts: dict[str, int] = {}
    # Teleport destinations and mover heights are read before any height changes, as the
    # engine would see them when the special fires.
    teleports = _teleports(ed, counts) if "teleports" in obstacles else []
    movers = _mover_heights(ed, nb, counts) if "movers" in obstacles else {}
    if "stairs" in obstacles:
        _build_stairs(ed, counts)
    doors = _open_doors(ed, nb, counts) if "doors" in obstacles else []
    _filter_things(ed, counts)
    return {"counts": counts, "movers": {str(k): v for k, v in movers.items()}, "teleports": teleports,
            "door_sectors": doors, "self_lines": _self_lines(ed)}


def _self_lines(ed) -> list[list[float]]:
    """[[x1, y1, x2, y2]] of passable two-sided lines with the same sector on both sides
    (teleport pads, trigger lines). ViZDoom's sector info lists them once, like a wall,
    so the geometry learns from here that they are not walls."""
    out = []
    for ln in ed.linedefs:
        if ln.front != 0xFFFF and ln.back != 0xFFFF and not ln.impassable and \
                ed.sidedefs[ln.front].sector == ed.sidedefs[ln.back].sector:
            a, b = ed.vertexes[ln.vx_a], ed.vertexes[ln.vx_b]
            out.append([float(a.x), float(a.y), float(b.x), float(b.y)])
    return out


def _atomic_write(path: Path, write) -> None:
    # Several env workers may prepare the same WAD at once: each writes its own temporary
    # file and the last rename wins (the contents are identical).
    with atomic_path(path, unique=True) as tmp:
        write(str(tmp))


def _prepared_whole(path: Path, info: dict) -> bool:
    """Whether the prepared WAD at ``path`` is the file its ``info`` describes: the recorded
    size and SHA-1 (older entries: a WAD header and lump directory that fit in the file). A
    truncated prepared WAD made ViZDoom fail ("Failed to allocate memory from system heap",
    SIGSEGV) on every run until the cache was deleted by hand; now it is rebuilt."""
    size = path.stat().st_size
    if "wad_size" in info:
        return size == info["wad_size"] and wad_sha1(str(path)) == info["wad_sha1"]
    import struct

    with open(path, "rb") as f:
        head = f.read(12)
        if len(head) < 12:
            return False
        magic, n, off = struct.unpack("<4sii", head)
        if magic not in (b"IWAD", b"PWAD") or n < 0 or off < 12 or off + 16 * n > size:
            return False
        f.seek(off)
        directory = f.read(16 * n)
    return all(o + ln <= size for o, ln in (struct.unpack_from("<ii", directory, 16 * k) for k in range(n)))


@lru_cache(maxsize=None)
def prepare_wad(wad_path: str, iwad: bool, obstacles: tuple[str, ...] = OBSTACLES) -> tuple[Path, dict]:
    """Prepare every map of a WAD; return (prepared WAD path, {map: info}), cached on disk.

    All maps go in one file so that one engine can switch maps (``set_doom_map``)
    without a restart. For an IWAD the file holds only the maps (the IWAD stays the base
    game); for a PWAD it is the PWAD's copy, its textures and other lumps included.
    """
    bad = [o for o in obstacles if o not in OBSTACLES]
    if bad:
        raise UserError(f"unknown obstacle kind(s) {', '.join(bad)}; valid: {', '.join(OBSTACLES)}")
    obstacles = tuple(o for o in OBSTACLES if o in obstacles)
    sha = wad_sha1(wad_path)
    key = hashlib.sha1(f"{PREPARE_VERSION}:{sha}:{','.join(obstacles)}".encode()).hexdigest()[:16]
    stem = f"{Path(wad_path).stem}-{key}"
    out_wad, out_info = prepared_dir() / f"{stem}.wad", prepared_dir() / f"{stem}.json"
    if out_wad.exists() and out_info.exists():
        try:
            info = json.loads(out_info.read_text())
            if _prepared_whole(out_wad, info):
                return out_wad, info["maps"]
        except (OSError, json.JSONDecodeError, KeyError, TypeError):
            pass  # a torn cache entry is rebuilt below
    import omg

    wad = omg.WAD(wad_path)
    out = omg.WAD() if iwad else wad
    maps = {}
    for name in list(wad.maps):
        ed = omg.MapEditor(wad.maps[name])
        maps[name] = _prepare_map(ed, obstacles)
        out.maps[name] = ed.to_lumps()
    for name in list(wad.udmfmaps):
        # UDMF maps (ViZDoom's own scenarios) are text, which omgifol's MapEditor does not
        # edit: they are used as shipped, and ``alp scenes stats`` says so.
        maps[name] = {"counts": {}, "movers": {}, "teleports": [], "door_sectors": [], "self_lines": [],
                      "note": "UDMF map: used as shipped (not prepared)"}
        if iwad:
            out.udmfmaps[name] = wad.udmfmaps[name]
    _atomic_write(out_wad, out.to_file)
    # What the prepared file must be to be served again (a truncated one crashed the engine).
    info = {"source": wad_path, "source_sha1": sha, "version": PREPARE_VERSION, "obstacles": list(obstacles),
            "wad_size": out_wad.stat().st_size, "wad_sha1": wad_sha1(str(out_wad)), "maps": maps}
    _atomic_write(out_info, lambda p: Path(p).write_text(json.dumps(info)))
    return out_wad, maps


def prepare(spec: SceneSpec, obstacles: tuple[str, ...] = OBSTACLES) -> PreparedMap:
    """The prepared copy of ``spec``'s map (its WAD is prepared on first use)."""
    wad, maps = prepare_wad(spec.wad_path, spec.iwad, tuple(obstacles))
    if spec.map not in maps:
        raise UserError(f"map {spec.map} not in {spec.wad_path}; valid: {', '.join(maps)}")
    return PreparedMap(spec.name, wad, wad.stem.rsplit("-", 1)[-1], tuple(o for o in OBSTACLES if o in obstacles),
                       maps[spec.map])


def prepare_scene(scene: str, obstacles: tuple[str, ...] = OBSTACLES) -> PreparedMap:
    return prepare(resolve_scene(scene), obstacles)
