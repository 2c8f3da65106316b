"""The geometry of a prepared map, probed once with ViZDoom and kept on disk: ``load_geometry``.

Apart from ``alp.envs.geometry`` (the geometry itself: sectors, walls, reachability, its npz
form) because probing needs the prepared map (``alp.envs.prepare``) and an engine
(``alp.envs.vizdoom_game``), and preparation uses the geometry's sector test: one module
for both made an import circle.
"""
from __future__ import annotations

import hashlib
import os
from functools import lru_cache
from pathlib import Path

import numpy as np

from alp.envs.geometry import MapGeometry, geometry_from_state, mark_self_lines

GEOMETRY_VERSION = 7  # 7: the probe's engine is seeded (GEOMETRY_PROBE_SEED): the same things on every cache
GEOMETRY_PROBE_SEED = 0


def cache_dir() -> Path:
    d = Path(os.environ.get("ALP_CACHE", Path.home() / ".cache" / "alp")) / "maps"
    d.mkdir(parents=True, exist_ok=True)
    return d


@lru_cache(maxsize=64)
def load_geometry(scene: str, obstacles: tuple[str, ...] | None = None) -> MapGeometry:
    """Geometry of the prepared ``scene`` ("wad:MAP"), from the disk cache or probed with
    ViZDoom on the prepared map. ``obstacles`` (default: all, the protocol's world) picks
    what the preparation handles; ``()`` is the map as shipped, doors closed."""
    # here, not at the top: importing this module (alp.data, alp.eval) loads no ViZDoom
    from alp.envs.prepare import OBSTACLES, prepare
    from alp.envs.scenes import resolve_scene
    from alp.envs.vizdoom_game import make_game, new_episode

    obstacles = OBSTACLES if obstacles is None else tuple(obstacles)
    spec = resolve_scene(scene)
    prepared = prepare(spec, obstacles)
    key = hashlib.sha1(f"{GEOMETRY_VERSION}:{prepared.key}:{spec.map}".encode()).hexdigest()[:16]
    path = cache_dir() / f"{spec.name.rsplit('/', 1)[-1].replace(':', '_')}-{key}.npz"
    if path.exists():
        try:
            return MapGeometry.from_npz(path)
        except Exception:  # a torn cache file is rebuilt, never trusted
            path.unlink(missing_ok=True)
    # A fixed engine seed: monsters take their first step before `freeze` lands, in a direction
    # the engine's RNG picks, and the solid things recorded here decide where the agent's moves
    # are blocked. Unseeded, whichever process first probed a map fixed its things for every
    # later run on that cache, so a run's trajectory depended on the cache's history (issue 29:
    # a smoke run on a cold cache collected 0 instances, on a warm one 3).
    game = make_game(spec, resolution="160x120", depth=False, labels=False, info=True, obstacles=obstacles,
                     seed=GEOMETRY_PROBE_SEED)
    try:
        new_episode(game)
        st = game.get_state()
        from vizdoom import GameVariable as GV
        start = (game.get_game_variable(GV.POSITION_X), game.get_game_variable(GV.POSITION_Y), game.get_game_variable(GV.ANGLE))
        geo = geometry_from_state(spec.name, st, start)
    finally:
        game.close()
    info = prepared.info
    mark_self_lines(geo, info.get("self_lines", []))
    geo.movers = {int(k): tuple(float(h) for h in v) for k, v in info["movers"].items()}
    geo.teleports = np.array(info["teleports"], dtype=np.float64).reshape(-1, 7)
    geo.counts = dict(info["counts"])
    geo.compute_reachability()
    geo.to_npz(path)
    return geo
