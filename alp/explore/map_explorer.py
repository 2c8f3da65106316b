"""A map-based explorer in the manner of ANS (Chaplot et al. 2020), without the learning.

ANS builds a top-down occupancy map from depth and pose and plans shortest paths to
waypoints a learned global policy picks. Here the waypoints are the nearest frontiers
(Yamauchi 1997: known-free cells beside unknown ones), so the explorer has no weights
and needs no training; it is not Neural SLAM (no learned mapper, no pose estimation:
it reads the true pose, ``info["pose"]``, and the depth labels, ``info["depth"]``,
which only this method is allowed to see).

Each step:
  1. mapping: the depth pixels become 3-D points in the camera frame (pinhole, ViZDoom's
     90 degree horizontal field of view, square pixels, eye 41 map units above the
     floor); points between ``min_obstacle_height`` and ``max_obstacle_height`` above
     the floor mark their cells occupied; along each image column the cells nearer than
     the column's nearest obstacle (and than ``free_range``) are marked free. ViZDoom's
     depth is invalid on floors and ceilings, so a column with no obstacle marks free
     space only up to ``free_range``;
  2. planning: obstacles are inflated by the player's radius; a minimum-cost path
     (scikit-image's ``MCP_Geometric``, Dijkstra on the 8-connected grid) runs from the
     agent to every cell, unknown cells costing ``unknown_cost`` (optimistic, as ANS);
     the goal is the nearest frontier at least ``min_goal_distance`` away, kept until
     reached (while a goal is kept, the search stops once it reaches the goal: the same
     path for less work);
  3. control: turn left or right until the path's point ``lookahead`` cells ahead lies
     within ``heading_tolerance`` degrees, then step forward. A blocked step marks the
     cell ahead occupied and replans.
With no reachable frontier left it turns on the spot (the map is then fully known).
Map units throughout; the grid has ``cell`` units per cell and grows as needed.
"""
from __future__ import annotations

import math

import numpy as np

# From the protocol, not from alp.envs.doom_env: no engine starts here.
from alp.protocol import FORWARD, MAP_UNITS_PER_METRE, TURN_LEFT, TURN_RIGHT

UNKNOWN, FREE, OCCUPIED = 0, 1, 2
EYE_HEIGHT = 41.0        # Doom's player view height, map units
PLAYER_RADIUS = 16.0

DEFAULTS = {
    "cell": 16.0,                 # map units per grid cell
    "hfov": 90.0,                 # ViZDoom's default horizontal field of view, degrees
    "free_range": 192.0,          # map units: free space marked at most this far (6 m)
    "obstacle_range": 1024.0,     # map units: occupied cells marked at most this far
    "min_obstacle_height": 20.0,  # above the agent's floor: lower is a step it climbs (24)
    "max_obstacle_height": 64.0,  # above: over its head (56 tall)
    "unknown_cost": 2.0,          # path cost of an unknown cell (a free cell costs 1)
    "min_goal_distance": 4,       # cells
    "goal_patience": 64,          # steps before a goal not yet reached is given up
    "lookahead": 3,               # cells along the path
    "heading_tolerance": 20.0,    # degrees; a turn is 30, so an aim within 15 always exists
    "inflation_cost": 8.0,        # extra cost of a cell within the player's radius of an obstacle
    "visit_goals": True,          # also aim at known-free cells the path has not passed near
    "visit_radius": 64.0,         # map units: "passed near" (the coverage metric's radius)
}


class OccupancyMap:
    """A growable grid of evidence counts; ``origin`` is the map-unit position of cell
    (0, 0)'s corner; rows are y, columns x.

    ``hits`` counts the frames that saw an obstacle in a cell, ``frees`` those whose rays
    crossed it (a cell the agent stood in counts ``STOOD`` frees). ``grid`` is OCCUPIED
    where hits outnumber frees, FREE where frees are seen, else UNKNOWN: a stray obstacle
    point (a grazing view of a wall, a sprite) is outvoted by the rays that pass it.
    """

    STOOD = 20

    def __init__(self, cell: float, centre: tuple[float, float], size: int = 64):
        self.cell = float(cell)
        self.hits = np.zeros((size, size), np.int32)
        self.frees = np.zeros((size, size), np.int32)
        self.visited = np.zeros((size, size), bool)  # cells within the visit radius of the path
        self.origin = np.array([centre[0] - size * cell / 2, centre[1] - size * cell / 2])

    def to_cell(self, xy: np.ndarray) -> np.ndarray:
        """[..., 2] map units (x, y) -> [..., 2] int (row, col)."""
        ij = np.floor((np.asarray(xy, np.float64) - self.origin) / self.cell).astype(np.int64)
        return ij[..., ::-1]

    def cell_centre(self, rc: np.ndarray) -> np.ndarray:
        rc = np.asarray(rc, np.float64)
        return self.origin + (rc[..., ::-1] + 0.5) * self.cell

    def ensure(self, xy: np.ndarray, margin: int = 4) -> None:
        """Grow the grid (by whole blocks) so the points ``xy`` [N, 2] lie inside with a margin."""
        rc = self.to_cell(xy)
        lo = np.minimum(rc.min(0) - margin, 0)
        hi = np.maximum(rc.max(0) + margin + 1 - np.array(self.hits.shape), 0)
        if (lo < 0).any() or (hi > 0).any():
            pad_lo, pad_hi = -lo + 32 * (lo < 0), hi + 32 * (hi > 0)  # grow in steps, not per cell
            pads = ((pad_lo[0], pad_hi[0]), (pad_lo[1], pad_hi[1]))
            self.hits = np.pad(self.hits, pads)
            self.frees = np.pad(self.frees, pads)
            self.visited = np.pad(self.visited, pads)
            self.origin = self.origin - pad_lo[::-1] * self.cell

    @property
    def grid(self) -> np.ndarray:
        """uint8 [h, w] of UNKNOWN / FREE / OCCUPIED."""
        return np.where(self.hits > self.frees, OCCUPIED, np.where(self.frees > 0, FREE, UNKNOWN)).astype(np.uint8)

    def mark(self, xy: np.ndarray, value: int, weight: int = 1) -> None:
        """Add one frame's evidence: the cells of points ``xy`` [N, 2] (each cell once) are
        seen FREE or OCCUPIED."""
        if len(xy) == 0:
            return
        self.ensure(xy)
        r, c = self.to_cell(xy).T
        counts = self.hits if value == OCCUPIED else self.frees
        # Each cell once: a boolean scatter over the grid, not np.unique(rc, axis=0), whose sort
        # of row-structured keys was 36 % of a map-explorer run's CPU (the same counts).
        seen = np.zeros(counts.shape, bool)
        seen[r, c] = True
        counts[seen] += weight

    def visit(self, xy: np.ndarray, radius: float) -> None:
        """Mark the cells within ``radius`` map units of the point ``xy`` [2] visited."""
        k = int(math.ceil(radius / self.cell))
        oy, ox = np.mgrid[-k:k + 1, -k:k + 1]
        disk = (oy ** 2 + ox ** 2) * self.cell ** 2 <= radius ** 2
        pts = np.asarray(xy, np.float64)[None] + np.stack([ox[disk], oy[disk]], 1) * self.cell
        self.ensure(pts)
        r, c = self.to_cell(pts).T
        self.visited[r, c] = True


def depth_points(depth_m: np.ndarray, hfov: float = 90.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Depth [H, W] metres (0 invalid) -> per pixel (forward, left, up) map units in the
    camera frame, each [H, W]. ViZDoom's depth is the distance along the view axis."""
    H, W = depth_m.shape
    f = (W / 2) / math.tan(math.radians(hfov) / 2)               # focal length, pixels (square pixels)
    u = (np.arange(W) + 0.5 - W / 2) / f                         # right per unit forward
    v = (np.arange(H) + 0.5 - H / 2) / f                         # down per unit forward
    z = depth_m.astype(np.float64) * MAP_UNITS_PER_METRE
    return z, -z * u[None, :], -z * v[:, None]


class FrontierExplorer:
    """One env's map, goal and controller (see the module docstring)."""

    def __init__(self, params: dict | None = None):
        self.p = {**DEFAULTS, **(params or {})}
        self.reset()

    def reset(self) -> None:
        self.map = None
        self.goal: tuple[int, int] | None = None
        self.pose: np.ndarray | None = None
        self.last_action: int | None = None
        self.goal_age = 0
        self.path_xy = []
        self.blocked_moves: set[tuple[int, int, int]] = set()  # (row, col, heading / 30): forward failed

    # ---- mapping ------------------------------------------------------------------
    def observe(self, depth_m: np.ndarray, pose, blocked: bool = False) -> None:
        """Add one frame: depth [H, W] metres, pose (x, y, heading deg CCW from +x)."""
        p = self.p
        pose = np.asarray(pose, np.float64)
        if self.map is None:
            self.reset()
            self.map = OccupancyMap(p["cell"], (pose[0], pose[1]))
        self.pose = pose
        self.path_xy.append(pose[:2].copy())
        m = self.map
        m.visit(pose[:2], p["visit_radius"])
        if blocked:  # a forward step was stopped: an obstacle the depth missed
            h = math.radians(pose[2])
            m.mark((pose[:2] + 1.5 * PLAYER_RADIUS * np.array([math.cos(h), math.sin(h)]))[None], OCCUPIED,
                   weight=m.STOOD)
            self.blocked_moves.add(self._move_key())
            self.goal = None
        fwd, left, up = depth_points(depth_m, p["hfov"])
        height = up + EYE_HEIGHT                                   # above the agent's floor
        valid = depth_m > 0
        obst = valid & (height > p["min_obstacle_height"]) & (height < p["max_obstacle_height"])
        c, s = math.cos(math.radians(pose[2])), math.sin(math.radians(pose[2]))

        def world(f_, l_):
            return np.stack([pose[0] + f_ * c - l_ * s, pose[1] + f_ * s + l_ * c], -1)

        near = obst & (fwd < p["obstacle_range"])
        m.mark(world(fwd[near], left[near]), OCCUPIED)
        # free along each column up to its nearest obstacle (forward distance), capped
        col_obst = np.where(obst, fwd, np.inf).min(0)              # [W]
        reach = np.minimum(col_obst - p["cell"], p["free_range"])  # stop a cell short of the wall
        W = depth_m.shape[1]
        f = (W / 2) / math.tan(math.radians(p["hfov"]) / 2)
        lateral = -(np.arange(W) + 0.5 - W / 2) / f                 # left per unit forward
        steps = np.arange(0.0, p["free_range"] + 1e-6, p["cell"] / 2)
        F = steps[None, :] * np.ones((W, 1))                        # [W, S]
        ok = F <= reach[:, None]
        Fv = F[ok]
        Lv = (lateral[:, None] * F)[ok]
        m.mark(world(Fv, Lv), FREE)
        m.mark(pose[None, :2], FREE, weight=m.STOOD)  # it stands there: free whatever was seen

    def _move_key(self) -> tuple[int, int, int]:
        r, c = self.map.to_cell(self.pose[:2])
        return int(r), int(c), int(round(self.pose[2] / 30.0)) % 12

    # ---- planning -----------------------------------------------------------------
    def _crop(self):
        """-> (crop of the grid [h, w], its inflated obstacles [h, w] bool, path costs [h, w],
        the agent's cell in the crop, crop offset (r0, c0))."""
        from scipy import ndimage

        g = self.map.grid
        known = np.argwhere(g != UNKNOWN)
        r0, c0 = np.maximum(known.min(0) - 2, 0)
        r1, c1 = np.minimum(known.max(0) + 3, g.shape)
        sub = g[r0:r1, c0:c1]
        radius = max(1, int(math.ceil(PLAYER_RADIUS / self.map.cell)))
        blocked = ndimage.binary_dilation(sub == OCCUPIED, iterations=radius)
        cost = np.where(sub == FREE, 1.0, self.p["unknown_cost"]) + np.where(blocked, self.p["inflation_cost"], 0.0)
        cost[sub == OCCUPIED] = np.inf  # inflated cells stay passable (dearly): a start beside a wall is not stuck
        start = tuple(self.map.to_cell(self.pose[:2]) - (r0, c0))
        cost[start] = 1.0  # the agent's own cell is free whatever the inflation says
        return sub, blocked, cost, start, (r0, c0)

    @staticmethod
    def _search(cost: np.ndarray, start: tuple, end: tuple | None = None):
        """Dijkstra from ``start`` -> (cumulative costs [h, w], MCP object for tracebacks).

        With ``end``, the search stops once ``end`` is settled: its cost and traceback are
        those of the full search (Dijkstra settles cells in the same order up to there;
        tests/test_map_explorer.py checks it), other cells may stay unsettled. Kept goals
        need no more, and this is most of the planner's time (docs/benchmarks.md).
        """
        from skimage.graph import MCP_Geometric

        mcp = MCP_Geometric(cost, fully_connected=True)
        if end is None:
            dist, _ = mcp.find_costs([start])
        else:
            dist, _ = mcp.find_costs([start], ends=[end], find_all_ends=True)
        return dist, mcp

    def _goals(self, sub: np.ndarray, blocked: np.ndarray, r0: int, c0: int) -> np.ndarray:
        """Candidate goal cells of the crop: frontiers (free beside unknown), and with
        ``visit_goals`` known-free cells not yet passed near; never beside an obstacle."""
        from scipy import ndimage

        near_unknown = ndimage.binary_dilation(sub == UNKNOWN, structure=np.ones((3, 3), bool))
        goal = near_unknown
        if self.p["visit_goals"]:
            goal = goal | ~self.map.visited[r0:r0 + sub.shape[0], c0:c0 + sub.shape[1]]
        return (sub == FREE) & goal & ~blocked

    def act(self) -> int:
        """The next action (0 forward, 1 left, 2 right) from the current map and pose."""
        a = self._act()
        self.last_action = a
        return a

    def _act(self) -> int:
        if self.map is None:
            return TURN_LEFT
        sub, blocked, cost, start, (r0, c0) = self._crop()
        here = np.asarray(start)
        mcp = None
        if self.goal is not None:
            gr, gc = self.goal[0] - r0, self.goal[1] - c0
            inside = 0 <= gr < sub.shape[0] and 0 <= gc < sub.shape[1]
            reached = max(abs(gr - here[0]), abs(gc - here[1])) < self.p["min_goal_distance"]
            # kept until reached, even once it is seen (no longer a frontier): dropping a goal as
            # soon as a turn reveals it made the agent turn back and forth on the spot
            self.goal_age += 1
            if not inside or reached or blocked[gr, gc] or self.goal_age > self.p["goal_patience"]:
                self.goal = None
            else:
                dist, mcp = self._search(cost, start, (gr, gc))
                if not np.isfinite(dist[gr, gc]):
                    self.goal = None
        if self.goal is None:
            dist, mcp = self._search(cost, start)
            front = self._goals(sub, blocked, r0, c0) & np.isfinite(dist)
            far = front & (np.maximum(*np.abs(np.indices(sub.shape) - here[:, None, None])) >=
                           self.p["min_goal_distance"])
            if not far.any():
                return TURN_LEFT  # nothing left to explore that can be reached: look around
            cand = np.argwhere(far)
            best = cand[np.argmin(dist[far])]
            self.goal = (int(best[0] + r0), int(best[1] + c0))
            self.goal_age = 0
        path = np.array(mcp.traceback((self.goal[0] - r0, self.goal[1] - c0)))  # [L, 2] start..goal
        target = path[min(int(self.p["lookahead"]), len(path) - 1)] + (r0, c0)
        d = self.map.cell_centre(target) - self.pose[:2]
        bearing = math.degrees(math.atan2(d[1], d[0])) - self.pose[2]
        bearing = (bearing + 180.0) % 360.0 - 180.0                # CCW positive: left
        if abs(bearing) <= self.p["heading_tolerance"] and self._move_key() not in self.blocked_moves:
            return FORWARD
        return TURN_LEFT if bearing >= 0 else TURN_RIGHT


def render_occupancy(omap: OccupancyMap, scene: str, path_xy: np.ndarray, out_png, title: str | None = None):
    """Two panels: the explorer's occupancy map (free light, occupied black, unknown grey)
    and the scene's true map (``alp.eval.maps.draw_map``), both with the path, same extent:
    the explored part (known cells and the path) with a margin, at least 1,024 map units
    across, since one episode sees a small part of a Doom level."""
    from matplotlib.figure import Figure

    from alp.envs.geometry_cache import load_geometry
    from alp.eval.maps import draw_map, save_figure

    geo = load_geometry(scene)
    fig = Figure(figsize=(10, 5))
    rgb = np.array([[0.6, 0.6, 0.6], [0.97, 0.97, 0.9], [0.05, 0.05, 0.05]])[omap.grid]
    h, w = omap.grid.shape
    x0, y0 = omap.origin
    path_xy = np.asarray(path_xy).reshape(-1, 2)
    known = np.argwhere(omap.grid != 0)  # [K, 2] (row, col) of free or occupied cells
    pts = np.concatenate([path_xy, known[:, ::-1] * omap.cell + (x0, y0)]) if len(known) else path_xy
    lo, hi = (pts.min(0), pts.max(0)) if len(pts) else (np.array(geo.bounds[:2]), np.array(geo.bounds[2:]))
    centre, half = (lo + hi) / 2, max(float((hi - lo).max()) * 0.6, 512.0)
    for k in range(2):
        ax = fig.add_subplot(1, 2, k + 1)
        if k == 0:
            ax.imshow(rgb, origin="lower", extent=(x0, x0 + w * omap.cell, y0, y0 + h * omap.cell),
                      interpolation="nearest")
            ax.set_aspect("equal")
            ax.set_title("occupancy map from depth and pose", fontsize=9)
        else:
            draw_map(ax, geo)
            ax.set_title(f"true map: {scene}", fontsize=9)
        ax.plot(path_xy[:, 0], path_xy[:, 1], "-", color="tab:red", lw=1.0)
        ax.scatter(path_xy[:1, 0], path_xy[:1, 1], color="tab:red", s=16, zorder=5)
        ax.set_xlim(centre[0] - half, centre[0] + half)
        ax.set_ylim(centre[1] - half, centre[1] + half)
        ax.set_xticks([])
        ax.set_yticks([])
    if title:
        fig.suptitle(title)
    return save_figure(fig, out_png)


class ExplorerPool:
    """One :class:`FrontierExplorer` per env of a vector env (the trainer's ``method.policy=map``).

    Its state (maps, goals) is saved in the trainer's checkpoint; the explorer is
    deterministic, so a resumed run acts as an uninterrupted one.
    """

    def __init__(self, num_envs: int, params: dict | None = None):
        unknown = set(params or {}) - set(DEFAULTS)
        if unknown:
            from alp.errors import UserError
            raise UserError(f"unknown explorer keys {sorted(unknown)}; valid: {', '.join(DEFAULTS)}")
        self.explorers = [FrontierExplorer(params) for _ in range(num_envs)]

    @staticmethod
    def _depth(depth):
        if depth is None:
            from alp.errors import UserError
            raise UserError("the map explorer needs depth: set env.labels=true")
        return depth

    def start(self, i: int, depth, pose) -> None:
        """Env ``i`` began an episode at ``pose`` seeing ``depth``."""
        self.explorers[i].reset()
        self.explorers[i].observe(self._depth(depth), pose)

    def observe(self, i: int, depth, pose, blocked: bool) -> None:
        self.explorers[i].observe(self._depth(depth), pose, bool(blocked))

    def act(self, sl: slice) -> np.ndarray:
        """Actions ``[n]`` int64 for the envs ``sl``."""
        return np.array([e.act() for e in self.explorers[sl]], np.int64)

    def state_dict(self) -> list[dict]:
        import copy
        return [copy.deepcopy(e.__dict__) for e in self.explorers]

    def load_state_dict(self, states: list[dict]) -> None:
        import copy
        for e, s in zip(self.explorers, states):
            e.__dict__.update(copy.deepcopy(s))
