"""Top-down maps (walls from the sector lines), sampled poses, trajectories, coverage."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from alp.envs.geometry import MapGeometry
from alp.envs.geometry_cache import load_geometry
from alp.fileio import atomic_path


class CoverageTracker:
    """Share of a scene's free reachable floor cells visited within ``radius`` map units.

    ``update(pose)`` marks the cells around the agent and returns coverage in [0, 1];
    ``reset()`` starts a new episode. ``radius`` 64 units (2 m) counts the floor the agent
    stood near, a proxy for "seen or visited" that needs no ray casting.
    """

    def __init__(self, scene: str | MapGeometry, radius: float = 64.0):
        self.geo = load_geometry(scene) if isinstance(scene, str) else scene
        self.radius = float(radius)
        self.total = int(self.geo.free.sum())
        r = int(np.ceil(radius / self.geo.cell))
        oy, ox = np.mgrid[-r:r + 1, -r:r + 1]
        keep = (ox ** 2 + oy ** 2) * self.geo.cell ** 2 <= radius ** 2
        self._offsets = np.stack([oy[keep], ox[keep]], 1)
        self.reset()

    def reset(self) -> None:
        self.visited = np.zeros_like(self.geo.free)

    def update(self, pose) -> float:
        ix = int((pose[0] - self.geo.grid_origin[0]) // self.geo.cell)
        iy = int((pose[1] - self.geo.grid_origin[1]) // self.geo.cell)
        cells = self._offsets + (iy, ix)
        ny, nx = self.visited.shape
        ok = (cells[:, 0] >= 0) & (cells[:, 0] < ny) & (cells[:, 1] >= 0) & (cells[:, 1] < nx)
        self.visited[cells[ok, 0], cells[ok, 1]] = True
        return self.coverage

    @property
    def cells(self) -> int:
        """Free reachable floor cells visited so far (``coverage`` is this over ``total``)."""
        return int((self.visited & self.geo.free).sum())

    @property
    def coverage(self) -> float:
        return float(self.cells) / max(self.total, 1)


def draw_map(ax, geo: MapGeometry, show_free: bool = True, show_objects: bool = True) -> None:
    """Walls (one-sided lines) black, steps and openings grey, free reachable floor shaded."""
    from matplotlib.collections import LineCollection

    from alp.protocol import CATEGORY_NAMES, category_of

    if show_free and geo.free is not None:
        x0, y0 = geo.grid_origin
        ny, nx = geo.free.shape
        ax.imshow(geo.free, origin="lower", extent=(x0, x0 + nx * geo.cell, y0, y0 + ny * geo.cell),
                  cmap="Greens", alpha=0.35, vmin=0, vmax=1.5, interpolation="nearest")
    one = geo.back < 0
    segs = geo.seg.reshape(-1, 2, 2)
    ax.add_collection(LineCollection(segs[~one], colors="0.65", linewidths=0.5))
    ax.add_collection(LineCollection(segs[one], colors="k", linewidths=0.8))
    if len(getattr(geo, "teleports", ())):  # teleport lines, and where they lead
        tp = np.asarray(geo.teleports)
        ax.add_collection(LineCollection(tp[:, :4].reshape(-1, 2, 2), colors="magenta", linewidths=1.2))
        ax.scatter(tp[:, 4], tp[:, 5], marker="*", s=18, c="magenta", zorder=3)
    if show_objects and geo.objects:
        colours = {1: "tab:red", 2: "tab:gray", 3: "tab:green", 4: "gold", 5: "tab:brown", 6: "tab:cyan",
                   7: "tab:purple", 8: "tab:orange"}
        for cid, name in CATEGORY_NAMES.items():
            pts = np.array([(x, y) for n, x, y in geo.objects if category_of(n) == cid]).reshape(-1, 2)
            if len(pts):
                ax.scatter(pts[:, 0], pts[:, 1], s=4, c=colours[cid], label=name, zorder=3, alpha=0.6)
    x0, y0, x1, y1 = geo.bounds
    ax.set_xlim(x0 - 32, x1 + 32)
    ax.set_ylim(y0 - 32, y1 + 32)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])


def draw_poses(ax, poses: np.ndarray, colour="magenta", arrow: float = 96.0, label: str | None = None) -> None:
    """Poses [N, 3] (x, y, heading deg) as dots with heading arrows."""
    poses = np.asarray(poses, dtype=float).reshape(-1, 3)
    if not len(poses):
        return
    h = np.deg2rad(poses[:, 2])
    ax.quiver(poses[:, 0], poses[:, 1], np.cos(h) * arrow, np.sin(h) * arrow, color=colour, angles="xy",
              scale_units="xy", scale=1, width=0.006, zorder=6)
    ax.scatter(poses[:, 0], poses[:, 1], s=30, c=colour, edgecolors="k", linewidths=0.6, zorder=7, label=label)


def save_figure(fig, out_png: str | os.PathLike) -> Path:
    out = Path(out_png)
    with atomic_path(out, mkdir=True) as tmp:  # the temp name has no image extension: say the format
        fig.savefig(tmp, dpi=110, bbox_inches="tight", format=out.suffix.lstrip(".") or "png")
    return out


def render_scene_maps(poses_by_scene: dict[str, np.ndarray], out_png, trajectories: bool = False,
                      cols: int = 3, title: str | None = None) -> Path:
    """One panel per scene: the map, with poses (dots + headings) or trajectories (lines)."""
    from matplotlib.figure import Figure

    scenes = sorted(poses_by_scene)
    rows = int(np.ceil(len(scenes) / cols)) or 1
    fig = Figure(figsize=(4.2 * min(cols, len(scenes) or 1), 4.2 * rows))
    for k, scene in enumerate(scenes):
        ax = fig.add_subplot(rows, min(cols, len(scenes)), k + 1)
        geo = load_geometry(scene)
        draw_map(ax, geo)
        data = poses_by_scene[scene]
        if trajectories:
            cmap = __import__("matplotlib").colormaps["tab10"]
            for j, traj in enumerate(data):
                traj = np.asarray(traj).reshape(-1, 3)
                ax.plot(traj[:, 0], traj[:, 1], "-", lw=1.0, color=cmap(j % 10), zorder=4)
                ax.scatter(traj[:1, 0], traj[:1, 1], marker="o", s=14, color=cmap(j % 10), zorder=5)
        else:
            draw_poses(ax, data)
        ax.set_title(f"{scene} ({len(data)})", fontsize=9)
    if title:
        fig.suptitle(title)
    return save_figure(fig, out_png)


def render_before_after(scenes: list[str], out_png) -> Path:
    """Top-down maps of ``scenes``: as shipped (top row) and prepared (bottom row); the
    free reachable floor is shaded green, labelled things are dots."""
    from matplotlib.figure import Figure

    from alp.envs.prepare import OBSTACLES
    from alp.envs.scene_stats import labelled_on_reachable, reachable_area_m2

    fig = Figure(figsize=(4.2 * len(scenes), 8.6))
    for k, s in enumerate(scenes):
        for row, (obs, what) in enumerate((((), "as shipped"), (OBSTACLES, "prepared"))):
            geo = load_geometry(s, obs)
            ax = fig.add_subplot(2, len(scenes), row * len(scenes) + k + 1)
            draw_map(ax, geo)
            t, r = labelled_on_reachable(geo)
            ax.set_title(f"{s} {what}: {reachable_area_m2(geo):.0f} m², {r}/{t} things", fontsize=8)
    fig.suptitle("reachable floor (green) before and after preparation")
    return save_figure(fig, out_png)
