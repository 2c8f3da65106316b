"""Top-down map geometry of a Doom level: sectors, lines, reachability, free space.

Built once per map from ViZDoom's sector and object info, then cached on disk
(``alp.envs.geometry_cache.load_geometry``), so the environment itself can run with those
(slow) per-frame info buffers off.

How reachability is decided (written down in docs/environment.md too):
  * the player is a 32x32 map-unit box (radius 16) and 56 units tall, and can step up
    at most 24 units, as in Doom;
  * two sectors are linked across a two-sided, non-blocking line when the step up is
    at most 24 and the opening (lowest ceiling minus highest floor) is at least 56;
    dropping down is always allowed, so links are directed;
  * the map is the prepared copy (``prepare.py``): doors stand open and stairs are built.
    A sector that a lift or floor mover moves is *multi-height*: the player may stand
    in it at any of its heights (as shipped, or where the special moves it), so a link
    exists when some pair of heights on the two sides satisfies the rule above;
  * a teleport line links the sector in front of it to its destination's sector;
  * the reachable sectors are those linked, by a directed search, from the sector of
    the map's player start;
  * a position is free when its box touches no line that would block the player at
    that floor height (one-sided, blocking, too high a step or too low an opening).
The free, reachable positions are rasterised on a grid of ``cell`` units; random
starts are drawn from that grid, then re-checked exactly.
"""
from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np

PLAYER_RADIUS = 16.0
PLAYER_HEIGHT = 56.0
MAX_STEP = 24.0

# Solid decorations block the player like walls (Doom's thing radius, map units): a start
# or step into one would put the player inside it, and the engine then stands it on top
# (seen: z 37 units above the floor on MAP21). Candlesticks, corpses, gore marked
# Nonsolid, and all pickups are not solid. Hanging things count too: conservative.
SOLID_THING_RADIUS = {
    "ExplosiveBarrel": 10, "BigTree": 32,
    **{n: 16 for n in (
        "BurningBarrel", "Candelabra", "Column", "ShortGreenColumn", "TallGreenColumn", "ShortRedColumn",
        "TallRedColumn", "SkullColumn", "HeartColumn", "EvilEye", "FloatingSkull", "TorchTree", "BlueTorch",
        "GreenTorch", "RedTorch", "ShortBlueTorch", "ShortGreenTorch", "ShortRedTorch", "Stalagtite", "TechPillar",
        "TechLamp", "TechLamp2", "HeadCandles", "HeadOnAStick", "HeadsOnAStick", "LiveStick", "DeadStick",
        "BloodyTwitch", "HangBNoBrain", "HangNoGuts", "HangTLookingDown", "HangTLookingUp", "HangTNoBrain",
        "HangTSkull", "Meat2", "Meat3", "Meat4", "Meat5", "BossBrain")},
    # The protocol's frozen monsters are solid too (Doom's radius 20).
    **{n: 20 for n in ("Zombieman", "ShotgunGuy", "ChaingunGuy", "DoomImp")},
}


@dataclasses.dataclass
class MapGeometry:
    """Geometry of one map. Units are Doom map units (about 32 to a metre).

    Attributes:
      floors, ceilings: [S] sector heights.
      seg: [L, 4] unique linedefs (x1, y1, x2, y2).
      front, back: [L] sector index on each side (back = -1 for one-sided lines).
      blocking: [L] bool, the line blocks the player whatever the heights.
      sec_lines: [M, 5] (sector, x1, y1, x2, y2), each sector's boundary (two-sided
        lines appear once per side); used for the point-in-sector parity test.
      start: (x, y, heading) of the map's player start.
      objects: list of (name, x, y) of the things at map start.
      reachable: [S] bool.
      grid_origin, cell, free: the free reachable grid, free[iy, ix] for the cell whose
        centre is origin + (ix + 0.5, iy + 0.5) * cell.
      movers: {sector: (floor heights)} of multi-height sectors (lifts, floor movers).
      teleports: [T, 7] (x1, y1, x2, y2, dest_x, dest_y, dest_angle) of teleport lines;
        crossing one from its front (right-hand) side moves the player to the destination.
      counts: what the preparation handled (doors, stairs, movers, teleports, ...).
    """

    scene: str
    floors: np.ndarray
    ceilings: np.ndarray
    seg: np.ndarray
    front: np.ndarray
    back: np.ndarray
    blocking: np.ndarray
    sec_lines: np.ndarray
    start: tuple[float, float, float]
    objects: list
    reachable: np.ndarray | None = None
    grid_origin: tuple[float, float] = (0.0, 0.0)
    cell: float = 16.0
    free: np.ndarray | None = None
    movers: dict = dataclasses.field(default_factory=dict)
    teleports: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 7)))
    counts: dict = dataclasses.field(default_factory=dict)

    def heights(self, sector: int) -> tuple[float, ...]:
        """The floor heights a player may stand at in ``sector`` (one unless it moves)."""
        return tuple(self.movers.get(int(sector), (float(self.floors[sector]),)))

    # ---- queries -------------------------------------------------------------------
    @property
    def bounds(self) -> tuple[float, float, float, float]:
        xs = self.seg[:, [0, 2]]
        ys = self.seg[:, [1, 3]]
        return float(xs.min()), float(ys.min()), float(xs.max()), float(ys.max())

    def sector_at(self, x: np.ndarray | float, y: np.ndarray | float) -> np.ndarray:
        """Sector index of each point ([N]), -1 outside every sector (parity test)."""
        px = np.atleast_1d(np.asarray(x, dtype=np.float64))
        py = np.atleast_1d(np.asarray(y, dtype=np.float64))
        sl = self.sec_lines
        ylo, yhi = np.minimum(sl[:, 2], sl[:, 4]), np.maximum(sl[:, 2], sl[:, 4])
        xhi = np.maximum(sl[:, 1], sl[:, 3])
        out = np.full(px.shape, -1, dtype=np.int64)
        for i in range(0, len(px), 2048):  # chunks keep the [N, M] temporaries small
            cx, cy = px[i:i + 2048], py[i:i + 2048]
            # Per chunk, only lines spanning its y-range and reaching right of it can be
            # crossed by the +x ray of the parity test (a thin strip of a grid meets few).
            keep = (ylo <= cy.max()) & (yhi >= cy.min()) & (xhi >= cx.min())
            s, x1, y1, x2, y2 = sl[keep].T
            qx, qy = cx[:, None], cy[:, None]
            crosses = (y1 > qy) != (y2 > qy)
            with np.errstate(divide="ignore", invalid="ignore"):
                xint = x1 + (qy - y1) * (x2 - x1) / (y2 - y1)
            hit = crosses & (qx < xint)  # [n, M]
            rows, cols = np.nonzero(hit)
            n_s = len(self.floors)
            # Sparse (point, sector) crossing counts; odd = inside by the even-odd rule.
            pair, cnt = np.unique(rows * n_s + s[cols].astype(np.int64), return_counts=True)
            pair = pair[cnt % 2 == 1]
            pr, ps = pair // n_s, pair % n_s
            # Some sectors' line lists are not closed polygons (seen in MAP16), and parity
            # over an open polygon is meaningless far away: a point must also lie in the
            # sector's bounding box. Where several sectors still claim it, the smallest
            # box wins (an inner sector rather than the one around it).
            bb = self._sector_boxes()
            qxs, qys = qx[pr, 0], qy[pr, 0]
            ok = (bb[ps, 0] <= qxs) & (qxs <= bb[ps, 2]) & (bb[ps, 1] <= qys) & (qys <= bb[ps, 3])
            pr, ps = pr[ok], ps[ok]
            area = (bb[ps, 2] - bb[ps, 0]) * (bb[ps, 3] - bb[ps, 1])
            order = np.lexsort((area, pr))  # by point, then smallest area first
            pr, ps = pr[order], ps[order]
            first = np.ones(len(pr), dtype=bool)
            first[1:] = pr[1:] != pr[:-1]
            chunk = np.full(len(qx), -1, dtype=np.int64)
            chunk[pr[first]] = ps[first]
            out[i:i + 2048] = chunk
        return out

    @property
    def things(self) -> np.ndarray:
        """[K, 3] solid things at map start: (x, y, radius)."""
        if getattr(self, "_things", None) is None:
            t = [(x, y, SOLID_THING_RADIUS[n]) for n, x, y in self.objects if n in SOLID_THING_RADIUS]
            self._things = np.array(t, dtype=np.float64).reshape(-1, 3)
        return self._things

    def may_see_a_labelled_thing(self, x: float, y: float, heading_deg: float, half_fov_deg: float = 45.0,
                                 thing_radius: float = 96.0, slack_deg: float = 5.0) -> bool:
        """False only when no labelled thing of the map's start (a protocol category) lies in the
        horizontal field of view from (x, y) looking along ``heading_deg`` (degrees, 0 = +x,
        counter-clockwise, as the engine's angle).

        The cone is 90 degrees (ViZDoom at 4:3), widened for each thing by its angular half-width
        at ``thing_radius`` map units (more than any category's sprite) and by ``slack_deg`` for a
        monster's first tics. Walls are not looked at, so True means "render and see". For
        ``collect_eval``: a draw this rejects would have shown no labelled thing, so skipping its
        render changes no image (tests/test_eval_collection.py checks it on real scenes)."""
        if getattr(self, "_labelled_xy", None) is None:
            from alp.protocol import category_of

            xy = [(tx, ty) for n, tx, ty in self.objects if category_of(n) is not None]
            self._labelled_xy = np.array(xy, dtype=np.float64).reshape(-1, 2)
        if len(self._labelled_xy) == 0:
            return False
        dx, dy = self._labelled_xy[:, 0] - x, self._labelled_xy[:, 1] - y
        d = np.hypot(dx, dy)
        off = np.abs((np.degrees(np.arctan2(dy, dx)) - heading_deg + 180.0) % 360.0 - 180.0)
        widen = np.degrees(np.arcsin(np.minimum(1.0, thing_radius / np.maximum(d, 1e-9))))
        return bool(np.any(off <= half_fov_deg + widen + slack_deg))

    def _sector_boxes(self) -> np.ndarray:
        """[S, 4] (x0, y0, x1, y1) of each sector's lines."""
        if getattr(self, "_bb", None) is None:
            bb = np.full((len(self.floors), 4), [np.inf, np.inf, -np.inf, -np.inf])
            s = self.sec_lines[:, 0].astype(np.int64)
            for c, fn in ((1, np.minimum), (2, np.minimum)):
                fn.at(bb[:, c - 1], s, np.minimum(self.sec_lines[:, c], self.sec_lines[:, c + 2]))
            for c in (1, 2):
                np.maximum.at(bb[:, c + 1], s, np.maximum(self.sec_lines[:, c], self.sec_lines[:, c + 2]))
            self._bb = bb
        return self._bb

    def _line_blocks(self, lines: np.ndarray, z: np.ndarray) -> np.ndarray:
        """[n, k] bool: would line ``lines[k]`` block a player standing at height ``z[n]``."""
        f, b = self.front[lines], self.back[lines]
        two = b >= 0
        bf = np.where(two, self.floors[np.maximum(b, 0)], np.inf)
        bc = np.where(two, self.ceilings[np.maximum(b, 0)], -np.inf)
        top_floor = np.maximum(self.floors[f], bf)
        low_ceil = np.minimum(self.ceilings[f], bc)
        static = (~two) | self.blocking[lines] | (low_ceil - top_floor < PLAYER_HEIGHT)
        return static[None, :] | (top_floor[None, :] - z[:, None] > MAX_STEP) | (low_ceil[None, :] - z[:, None] < PLAYER_HEIGHT)

    def box_hits(self, x: np.ndarray, y: np.ndarray, lines: np.ndarray, r: float = PLAYER_RADIUS) -> np.ndarray:
        """[n, k] bool: the player's box at (x[n], y[n]) touches line ``lines[k]``."""
        x1, y1, x2, y2 = (self.seg[lines, j][None, :] for j in range(4))
        x, y = x[:, None], y[:, None]
        overlap = (np.minimum(x1, x2) < x + r) & (np.maximum(x1, x2) > x - r) & \
                  (np.minimum(y1, y2) < y + r) & (np.maximum(y1, y2) > y - r)
        dx, dy = x2 - x1, y2 - y1
        # Side of each box corner against the line; the box touches it when corners differ
        # (Doom's P_BoxOnLineSide, in floating point).
        sides = [np.sign(dx * (cy - y1) - dy * (cx - x1))
                 for cx, cy in ((x - r, y - r), (x + r, y - r), (x - r, y + r), (x + r, y + r))]
        s = np.stack(sides)
        straddle = (s.min(axis=0) < 0) & (s.max(axis=0) > 0) | (s == 0).any(axis=0)
        return overlap & straddle

    def is_free(self, x, y, z=None) -> np.ndarray:
        """[N] bool: the player box at (x, y) standing at floor height z is not blocked."""
        x = np.atleast_1d(np.asarray(x, dtype=np.float64))
        y = np.atleast_1d(np.asarray(y, dtype=np.float64))
        sec = self.sector_at(x, y)
        if z is None:
            z = np.where(sec >= 0, self.floors[np.maximum(sec, 0)], 0.0)
        z = np.broadcast_to(np.asarray(z, dtype=np.float64), x.shape)
        r = PLAYER_RADIUS
        lx0 = np.minimum(self.seg[:, 0], self.seg[:, 2]); lx1 = np.maximum(self.seg[:, 0], self.seg[:, 2])
        ly0 = np.minimum(self.seg[:, 1], self.seg[:, 3]); ly1 = np.maximum(self.seg[:, 1], self.seg[:, 3])
        near = np.nonzero((lx0 < x.max() + r) & (lx1 > x.min() - r) & (ly0 < y.max() + r) & (ly1 > y.min() - r))[0]
        ok = sec >= 0
        if len(near):
            blocked = (self.box_hits(x, y, near) & self._line_blocks(near, z)).any(axis=1)
            ok &= ~blocked
        th = self.things
        if len(th):
            reach = r + th[None, :, 2]
            ok &= ~((np.abs(x[:, None] - th[None, :, 0]) < reach) & (np.abs(y[:, None] - th[None, :, 1]) < reach)).any(1)
        return ok

    def floor_under_box(self, x, y) -> np.ndarray:
        """[N] the highest floor under the player's box at (x, y): the sector's floor or a
        higher one across a two-sided line the box overlaps (Doom's floorz)."""
        x = np.atleast_1d(np.asarray(x, dtype=np.float64))
        y = np.atleast_1d(np.asarray(y, dtype=np.float64))
        sec = self.sector_at(x, y)
        z = np.where(sec >= 0, self.floors[np.maximum(sec, 0)], 0.0)
        lines = np.nonzero((self.back >= 0) & ~self.blocking)[0]
        if len(lines):
            top = np.maximum(self.floors[self.front[lines]], self.floors[self.back[lines]])
            hit = self.box_hits(x, y, lines)
            z = np.maximum(z, np.where(hit, top[None, :], -np.inf).max(axis=1))
        return z

    BUCKET = 64.0  # map units per side of the line-lookup buckets

    def _buckets(self) -> dict:
        """{(bx, by): [line indices]} for lines whose box (grown by the player radius) meets the bucket."""
        if getattr(self, "_bk", None) is None:
            bk: dict = {}
            B, r = self.BUCKET, PLAYER_RADIUS + 1.0

            def add(x0, y0, x1, y1, item):
                for bx in range(int((x0 - r) // B), int((x1 + r) // B) + 1):
                    for by in range(int((y0 - r) // B), int((y1 + r) // B) + 1):
                        bk.setdefault((bx, by), []).append(item)

            for k, (x1, y1, x2, y2) in enumerate(self.seg.tolist()):
                add(min(x1, x2), min(y1, y2), max(x1, x2), max(y1, y2), k)
            for k, (tx, ty, tr) in enumerate(self.things.tolist()):
                add(tx - tr, ty - tr, tx + tr, ty + tr, -1 - k)  # negative: a thing
            self._bk = bk
            self._tbk: dict = {}
            for k, (x1, y1, x2, y2, *_d) in enumerate(self.teleports.tolist()):
                for bx in range(int(min(x1, x2) // B) - 1, int(max(x1, x2) // B) + 2):
                    for by in range(int(min(y1, y2) // B) - 1, int(max(y1, y2) // B) + 2):
                        self._tbk.setdefault((bx, by), []).append(k)
            self._teleports_py = [tuple(t) for t in self.teleports.tolist()]
            self._things_py = [tuple(t) for t in self.things.tolist()]
            # Python floats: numpy scalars are several times slower in the loop below.
            self._floors_py, self._ceils_py = self.floors.tolist(), self.ceilings.tolist()
            self._heights_py = [self.heights(i) for i in range(len(self.floors))]
            # Per-line tuples for the pure-Python hot loop below; the last entry says
            # whether a side is multi-height (the slow, any-pair-of-heights test).
            mv = set(self.movers)
            self._lines_py = [(x1, y1, x2, y2, int(f), int(b), bool(bl), int(f) in mv or int(b) in mv)
                              for (x1, y1, x2, y2), f, b, bl in
                              zip(self.seg.tolist(), self.front.tolist(), self.back.tolist(), self.blocking.tolist())]
        return self._bk

    def _passable(self, f: int, b: int, cur: int) -> bool:
        """Can a player in sector ``cur`` have its box over the two-sided line (f, b)?

        Some choice of heights (the player's in ``cur``, each side's floor) must leave
        the step up at most MAX_STEP and the headroom at least PLAYER_HEIGHT, Doom's rule
        for one height per sector; a multi-height sector offers each of its heights.
        """
        hs = self._heights_py
        low_ceil = min(self._ceils_py[f], self._ceils_py[b])
        for z in hs[cur] if cur >= 0 else (0.0,):
            for hf in ((z,) if f == cur else hs[f]):
                for hb in ((z,) if b == cur else hs[b]):
                    top = max(hf, hb)
                    if low_ceil - top >= PLAYER_HEIGHT and top - z <= MAX_STEP and low_ceil - z >= PLAYER_HEIGHT:
                        return True
        return False

    # Longer than 80 lines on purpose: one increment loop whose state (position, tracked
    # sector, floor, teleport) changes together at each crossed line, mirroring the engine's
    # own move; split into helpers, that state would travel through every call of the hot path.
    def move(self, x: float, y: float, heading_deg: float, distance: float, sector: int | None = None,
             step: float = 4.0) -> tuple[float, float, bool]:
        """Slide-free straight move: returns (x', y', blocked).

        Advances in ``step``-unit increments (under half the 32-unit box, so the box
        touches every line the path crosses at some increment) and stops at the last
        free position, as the engine stops the player. The floor height used for steps is
        that of the sector the player is in, updated as the path crosses two-sided lines.
        Crossing a teleport line from its front side ends the move at its destination,
        facing the destination's angle, as the engine would. Afterwards ``last_sector``
        is the sector of the returned position and ``last_teleport`` the destination
        (x, y, angle) or None. This runs every forward step, so it is plain Python over
        the few lines in nearby buckets rather than numpy over the map (numpy's per-call
        overhead was most of an env step).
        """
        import math

        bk = self._buckets()
        self.last_teleport = None
        if sector is None:
            sector = int(self.sector_at(x, y)[0])
        h = math.radians(heading_deg)
        c, s_ = math.cos(h), math.sin(h)
        ex, ey = x + distance * c, y + distance * s_
        B = self.BUCKET
        cand: set = set()
        tcand: set = set()
        for bx in range(int(min(x, ex) // B), int(max(x, ex) // B) + 1):
            for by in range(int(min(y, ey) // B), int(max(y, ey) // B) + 1):
                cand.update(bk.get((bx, by), ()))
                tcand.update(self._tbk.get((bx, by), ()))
        r = PLAYER_RADIUS
        # Only what the swept box can touch; in open space this leaves nothing to test.
        sx0, sx1 = min(x, ex) - r, max(x, ex) + r
        sy0, sy1 = min(y, ey) - r, max(y, ey) + r
        lines = [ln for ln in (self._lines_py[k] for k in cand if k >= 0)
                 if min(ln[0], ln[2]) < sx1 and max(ln[0], ln[2]) > sx0 and min(ln[1], ln[3]) < sy1
                 and max(ln[1], ln[3]) > sy0]
        things = [self._things_py[-1 - k] for k in cand if k < 0]
        teleports = [self._teleports_py[k] for k in tcand]
        floors, ceils = self._floors_py, self._ceils_py
        n = max(1, int(math.ceil(distance / step)))
        px, py, sec = x, y, sector
        # z: the floor the player stands on, the highest floor under its box as in Doom
        # (P_CheckPosition's floorz), so a box still over a ledge it dropped from stands
        # on the ledge rather than being stuck against it.
        z = floors[sec] if sec >= 0 else 0.0
        for (x1, y1, x2, y2, f, b, bl, multi) in lines:
            if b >= 0 and not bl and not multi and _box_touches(x, y, r, x1, y1, x2, y2):
                z = max(z, floors[f], floors[b])
        for i in range(1, n + 1):
            t = distance * i / n
            qx, qy = x + t * c, y + t * s_
            new_sec = sec
            blocked = False
            z_under = -math.inf
            for (x1, y1, x2, y2, f, b, bl, multi) in lines:
                dx, dy = x2 - x1, y2 - y1
                # Did the centre cross this line on the way (to track the sector)?
                s0 = dx * (py - y1) - dy * (px - x1)
                s1 = dx * (qy - y1) - dy * (qx - x1)
                if b >= 0 and (s0 == 0 or s1 == 0) and s0 != s1:
                    # The path starts or ends exactly on this line's extension (integer
                    # starts on axis-aligned lines): which side it is on is ambiguous, so the
                    # sector is looked up exactly below.
                    new_sec = -2
                elif b >= 0 and (s0 > 0) != (s1 > 0) and _segments_cross(px, py, qx, qy, x1, y1, x2, y2):
                    if new_sec == -2:
                        pass
                    elif new_sec == f:
                        new_sec = b
                    elif new_sec == b:
                        new_sec = f
                    else:  # a line of other sectors: the path started on a line or vertex;
                        new_sec = -2  # look the sector up exactly below (rare)
                # Does the box touch it (P_BoxOnLineSide)?
                if min(x1, x2) >= qx + r or max(x1, x2) <= qx - r or min(y1, y2) >= qy + r or max(y1, y2) <= qy - r:
                    continue
                c1 = dx * (qy - r - y1) - dy * (qx - r - x1)
                c2 = dx * (qy - r - y1) - dy * (qx + r - x1)
                c3 = dx * (qy + r - y1) - dy * (qx - r - x1)
                c4 = dx * (qy + r - y1) - dy * (qx + r - x1)
                lo, hi = min(c1, c2, c3, c4), max(c1, c2, c3, c4)
                if not (lo < 0 < hi or 0 in (c1, c2, c3, c4)):
                    continue
                if b < 0 or bl:
                    blocked = True
                    break
                if multi:
                    if not self._passable(f, b, sec):
                        blocked = True
                        break
                    continue
                top_floor = max(floors[f], floors[b])
                low_ceil = min(ceils[f], ceils[b])
                if low_ceil - top_floor < PLAYER_HEIGHT or top_floor - z > MAX_STEP or low_ceil - z < PLAYER_HEIGHT:
                    blocked = True
                    break
                z_under = max(z_under, top_floor)
            for tx, ty, tr in things:
                if abs(qx - tx) < r + tr and abs(qy - ty) < r + tr:
                    blocked = True
                    break
            if blocked:
                self.last_sector = sec
                return float(px), float(py), True
            for (x1, y1, x2, y2, dx_, dy_, da) in teleports:
                # Doom teleports only a crossing from the front (right-hand) side.
                s0 = (x2 - x1) * (py - y1) - (y2 - y1) * (px - x1)
                s1 = (x2 - x1) * (qy - y1) - (y2 - y1) * (qx - x1)
                if s0 < 0 <= s1 and _segments_cross(px, py, qx, qy, x1, y1, x2, y2) and self._dest_free(dx_, dy_):
                    self.last_sector = int(self.sector_at(dx_, dy_)[0])
                    self.last_teleport = (float(dx_), float(dy_), float(da) % 360.0)
                    return float(dx_), float(dy_), False
            if new_sec == -2:
                new_sec = int(self.sector_at(qx, qy)[0])
            px, py, sec = qx, qy, new_sec
            z = max(floors[sec] if sec >= 0 else 0.0, z_under)
        self.last_sector = sec
        return float(px), float(py), False

    def _dest_free(self, x: float, y: float) -> bool:
        cache = self.__dict__.setdefault("_dest_ok", {})
        if (x, y) not in cache:
            cache[(x, y)] = bool(self.is_free(x, y)[0])
        return cache[(x, y)]

    def floor_at(self, x: float, y: float) -> float:
        s = self.sector_at(x, y)[0]
        return float(self.floors[s]) if s >= 0 else 0.0

    # ---- reachability and the free grid -------------------------------------------
    def compute_reachability(self, cell: float = 16.0) -> None:
        n = len(self.floors)
        links: list[list[int]] = [[] for _ in range(n)]
        for k in np.nonzero(self.back >= 0)[0]:
            if self.blocking[k]:
                continue
            a, b = int(self.front[k]), int(self.back[k])
            low_ceil = min(self.ceilings[a], self.ceilings[b])
            for u, v in ((a, b), (b, a)):
                # Some height in u to some height in v: a step up of at most MAX_STEP
                # (drops are free) with the headroom of the opening.
                if any(hv - hu <= MAX_STEP and low_ceil - max(hu, hv) >= PLAYER_HEIGHT
                       for hu in self.heights(u) for hv in self.heights(v)):
                    links[u].append(v)
        for x1, y1, x2, y2, dx, dy, _ in self.teleports.tolist():
            # The sector in front of the line (its right-hand side) to the destination's.
            mx, my, ln = (x1 + x2) / 2, (y1 + y2) / 2, max(np.hypot(x2 - x1, y2 - y1), 1e-9)
            src = int(self.sector_at(mx + 2 * (y2 - y1) / ln, my - 2 * (x2 - x1) / ln)[0])
            dst = int(self.sector_at(dx, dy)[0])
            if src >= 0 and dst >= 0 and self.is_free(dx, dy)[0]:
                links[src].append(dst)
        reach = np.zeros(n, dtype=bool)
        start = int(self.sector_at(self.start[0], self.start[1])[0])
        stack = [start] if start >= 0 else []
        while stack:
            s = stack.pop()
            if reach[s]:
                continue
            reach[s] = True
            stack.extend(t for t in links[s] if not reach[t])
        self.reachable = reach
        x0, y0, x1, y1 = self.bounds
        self.cell = float(cell)
        self.grid_origin = (x0, y0)
        nx, ny = int(np.ceil((x1 - x0) / cell)), int(np.ceil((y1 - y0) / cell))
        cx = x0 + (np.arange(nx) + 0.5) * cell
        cy = y0 + (np.arange(ny) + 0.5) * cell
        gx, gy = np.meshgrid(cx, cy)
        gx, gy = gx.ravel(), gy.ravel()
        sec = self.sector_at(gx, gy)
        cand = np.nonzero((sec >= 0) & reach[np.maximum(sec, 0)])[0]
        free = np.zeros(gx.shape, dtype=bool)
        # One grid row at a time: a thin strip meets few lines, which keeps the [points,
        # lines] arrays of is_free small (chunks of scattered cells met most of the map).
        rows = cand // nx
        bounds = np.flatnonzero(np.diff(rows)) + 1
        for idx in np.split(cand, bounds):
            if len(idx):
                free[idx] = self.is_free(gx[idx], gy[idx], self.floors[sec[idx]])
        self.free = free.reshape(ny, nx)

    def cell_centres(self) -> np.ndarray:
        """[F, 2] centres of the free reachable cells."""
        iy, ix = np.nonzero(self.free)
        return np.stack([self.grid_origin[0] + (ix + 0.5) * self.cell, self.grid_origin[1] + (iy + 0.5) * self.cell], 1)

    def sample_pose(self, rng: np.random.Generator, max_tries: int = 1000) -> tuple[float, float, float]:
        """A random free, reachable position (integer map units) and a heading in [0, 360)."""
        centres = self.cell_centres()
        if len(centres) == 0:
            raise RuntimeError(f"{self.scene}: no free reachable cell")
        for _ in range(max_tries):
            cx, cy = centres[rng.integers(len(centres))]
            # Integer positions: the engine's warp takes whole map units.
            x = float(np.round(cx + rng.uniform(-self.cell / 2, self.cell / 2)))
            y = float(np.round(cy + rng.uniform(-self.cell / 2, self.cell / 2)))
            s = self.sector_at(x, y)[0]
            if s >= 0 and self.reachable[s] and self.is_free(x, y)[0]:
                return x, y, float(rng.uniform(0.0, 360.0))
        raise RuntimeError(f"{self.scene}: could not sample a free pose in {max_tries} tries")

    # ---- persistence ---------------------------------------------------------------
    def to_npz(self, path: Path) -> None:
        from alp.fileio import atomic_open

        # A file object: savez appends no ".npz" to the temp name. unique: env workers that
        # load one map at once each write their own and the last rename wins.
        with atomic_open(path, "wb", unique=True) as f:
            np.savez_compressed(
                f, floors=self.floors, ceilings=self.ceilings, seg=self.seg, front=self.front, back=self.back,
                blocking=self.blocking, sec_lines=self.sec_lines, start=np.array(self.start), reachable=self.reachable,
                grid_origin=np.array(self.grid_origin), cell=np.array(self.cell), free=self.free,
                objects=np.array(json.dumps(self.objects)), scene=np.array(self.scene),
                movers=np.array(json.dumps({str(k): list(v) for k, v in self.movers.items()})),
                teleports=self.teleports, counts=np.array(json.dumps(self.counts)))

    @classmethod
    def from_npz(cls, path: Path) -> "MapGeometry":
        d = np.load(path, allow_pickle=False)
        return cls(scene=str(d["scene"]), floors=d["floors"], ceilings=d["ceilings"], seg=d["seg"], front=d["front"],
                   back=d["back"], blocking=d["blocking"], sec_lines=d["sec_lines"], start=tuple(d["start"].tolist()),
                   objects=[tuple(o) for o in json.loads(str(d["objects"]))], reachable=d["reachable"],
                   grid_origin=tuple(d["grid_origin"].tolist()), cell=float(d["cell"]), free=d["free"],
                   movers={int(k): tuple(v) for k, v in json.loads(str(d["movers"])).items()},
                   teleports=d["teleports"], counts=json.loads(str(d["counts"])))


def geometry_from_state(scene: str, state, start: tuple[float, float, float]) -> MapGeometry:
    """Build a MapGeometry from a ViZDoom state with sectors and objects info."""
    floors = np.array([s.floor_height for s in state.sectors], dtype=np.float64)
    ceilings = np.array([s.ceiling_height for s in state.sectors], dtype=np.float64)
    sec_lines, seen = [], {}
    for si, sec in enumerate(state.sectors):
        for ln in sec.lines:
            sec_lines.append((si, ln.x1, ln.y1, ln.x2, ln.y2))
            key = (min((ln.x1, ln.y1), (ln.x2, ln.y2)), max((ln.x1, ln.y1), (ln.x2, ln.y2)))
            entry = seen.setdefault(key, [ln.x1, ln.y1, ln.x2, ln.y2, [], False])
            if si not in entry[4]:
                entry[4].append(si)
            entry[5] = entry[5] or bool(ln.is_blocking)
    seg, front, back, blocking = [], [], [], []
    for x1, y1, x2, y2, secs, blk in seen.values():
        seg.append((x1, y1, x2, y2))
        front.append(secs[0])
        back.append(secs[1] if len(secs) > 1 else -1)
        # A line only one sector lists is one-sided: a wall.
        blocking.append(blk and len(secs) > 1)
    objects = [(o.name, float(o.position_x), float(o.position_y)) for o in state.objects if o.name != "DoomPlayer"]
    return MapGeometry(scene=scene, floors=floors, ceilings=ceilings, seg=np.array(seg, dtype=np.float64),
                       front=np.array(front), back=np.array(back), blocking=np.array(blocking, dtype=bool),
                       sec_lines=np.array(sec_lines, dtype=np.float64), start=start, objects=objects)


def mark_self_lines(geo: MapGeometry, lines: list) -> None:
    """Make the lines ``[[x1, y1, x2, y2]]`` two-sided with the same sector on both sides."""
    where = {}
    for k, (x1, y1, x2, y2) in enumerate(geo.seg.tolist()):
        where[(min((x1, y1), (x2, y2)), max((x1, y1), (x2, y2)))] = k
    for x1, y1, x2, y2 in lines:
        k = where.get((min((x1, y1), (x2, y2)), max((x1, y1), (x2, y2))))
        if k is not None and geo.back[k] < 0:
            geo.back[k] = geo.front[k]
            geo.blocking[k] = False


def _box_touches(x, y, r, x1, y1, x2, y2) -> bool:
    """Does the box of half-side ``r`` at (x, y) touch the line segment (P_BoxOnLineSide)?"""
    if min(x1, x2) >= x + r or max(x1, x2) <= x - r or min(y1, y2) >= y + r or max(y1, y2) <= y - r:
        return False
    dx, dy = x2 - x1, y2 - y1
    c = [dx * (cy - y1) - dy * (cx - x1) for cx, cy in ((x - r, y - r), (x + r, y - r), (x - r, y + r), (x + r, y + r))]
    return min(c) < 0 < max(c) or 0 in c


def _segments_cross(px, py, qx, qy, x1, y1, x2, y2) -> bool:
    """Does the path p->q cross the line segment (x1, y1)-(x2, y2) (not just its extension)?"""
    a0 = (qx - px) * (y1 - py) - (qy - py) * (x1 - px)
    a1 = (qx - px) * (y2 - py) - (qy - py) * (x2 - px)
    return (a0 > 0) != (a1 > 0)
