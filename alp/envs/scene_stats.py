"""What the prepared maps change: reachable floor, labelled things on it, obstacles handled.

``alp scenes stats`` prints this per map and per split; ``docs/environment.md`` quotes it.
"""
from __future__ import annotations

import numpy as np

from alp.envs.geometry import MapGeometry
from alp.envs.geometry_cache import load_geometry
from alp.envs.prepare import OBSTACLES
from alp.protocol import MAP_UNITS_PER_METRE, category_of


def reachable_area_m2(geo: MapGeometry) -> float:
    """Free reachable floor (the random-start grid) in square metres."""
    return float(geo.free.sum()) * geo.cell ** 2 / MAP_UNITS_PER_METRE ** 2


def labelled_on_reachable(geo: MapGeometry) -> tuple[int, int]:
    """(labelled things at map start, those in a reachable sector)."""
    pts = np.array([(x, y) for n, x, y in geo.objects if category_of(n) is not None], dtype=np.float64).reshape(-1, 2)
    if not len(pts):
        return 0, 0
    sec = geo.sector_at(pts[:, 0], pts[:, 1])
    return len(pts), int(((sec >= 0) & geo.reachable[np.maximum(sec, 0)]).sum())


def scene_stats(scene: str, obstacles: tuple[str, ...] = OBSTACLES) -> dict:
    """One map, as shipped (``before``) and prepared with ``obstacles`` (``after``)."""
    before, after = load_geometry(scene, ()), load_geometry(scene, tuple(obstacles))
    things, reach_after = labelled_on_reachable(after)
    _, reach_before = labelled_on_reachable(before)
    c = after.counts
    return {"scene": scene, "area_before_m2": reachable_area_m2(before), "area_after_m2": reachable_area_m2(after),
            "things": things, "reachable_before": reach_before, "reachable_after": reach_after,
            "doors": c.get("doors", 0), "stairs": c.get("stairs", 0), "movers": c.get("movers", 0),
            "teleports": c.get("teleports", 0)}


def cumulative_shares(scenes: list[str]) -> list[tuple[str, float]]:
    """Share of labelled things on reachable floor as each obstacle kind is handled in turn."""
    out = []
    for i in range(len(OBSTACLES) + 1):
        obs = OBSTACLES[:i]
        tot = reach = 0
        for s in scenes:
            t, r = labelled_on_reachable(load_geometry(s, obs))
            tot, reach = tot + t, reach + r
        out.append(("none" if not obs else "+".join(obs), reach / max(tot, 1)))
    return out


def format_table(rows: list[dict], label: str) -> str:
    head = ("| map | floor before (m²) | floor after (m²) | labelled things | reachable before | reachable after "
            "| doors opened | stairs built | lifts/movers | teleports |\n|---|---|---|---|---|---|---|---|---|---|")
    lines = [head]
    for r in rows:
        lines.append(f"| {r['scene']} | {r['area_before_m2']:.0f} | {r['area_after_m2']:.0f} | {r['things']} | "
                     f"{r['reachable_before'] / max(r['things'], 1):.0%} | {r['reachable_after'] / max(r['things'], 1):.0%} "
                     f"| {r['doors']} | {r['stairs']} | {r['movers']} | {r['teleports']} |")
    tot = {k: sum(r[k] for r in rows) for k in rows[0] if k != "scene"} if rows else {}
    if rows:
        lines.append(f"| **{label} ({len(rows)} maps)** | {tot['area_before_m2']:.0f} | {tot['area_after_m2']:.0f} | "
                     f"{tot['things']} | {100 * tot['reachable_before'] / max(tot['things'], 1):.1f} % | "
                     f"{100 * tot['reachable_after'] / max(tot['things'], 1):.1f} % | {tot['doors']} | {tot['stairs']} "
                     f"| {tot['movers']} | {tot['teleports']} |")
    return "\n".join(lines)

