"""Exact collision of the robot's rectangle against occupied cells, for every pose of every rollout.

What counts as an obstacle: OCCUPIED cells of ``MapSnapshot.tri`` (optionally UNKNOWN ones too), each a
``res x res`` square, except where the latest revolutions' returns (``MapSnapshot.hits``, mapping/hits.py)
explain a cell: there the returns themselves are the obstacle, so a wall is where they say, not at a 5 cm cell
edge up to a cell in front of it (a 0.58 m robot has 4 cm a side in a 0.66 m door). A cell holding returns is
tested point by point (a pose touches when a point lies inside the rectangle); a cell the grid holds occupied
that some return explains but none lies in (the grid marks hits 3 cm beyond the return) is free; every other
occupied cell stays a square (beyond the points' memory, unknown, out of sight). Not the inflated grid: the
planner keeps the centre away from walls; here the true shape decides, so the robot can rotate alongside a wall
or pass a doorway the inflation calls lethal for its centre.

A pose collides when its rectangle (half-extents ``a`` along the heading, ``b`` across, padding included) and a
cell square overlap or touch; the test is the separating-axis theorem on the four axes (grid x/y, robot
forward/left), exact in floating point. To keep one DWA cycle within milliseconds, a numba kernel first looks up the
distance transform at the pose: a pose far from every obstacle (> circumscribed radius + one cell diagonal) is
clear, one whose nearest obstacle lies inside the inscribed circle wherever in their cells the pose and the
obstacle are (distance transform < inscribed half-extent - two half-diagonals: one for the pose within its cell,
one for the points within theirs) collides, and only the band in between runs the exact test, over the occupied cells under the rectangle's bounding box (found row by row through a
next-occupied-column table, so free cells cost nothing). A rollout stops at its first collision.

The same pass reads the planner's cost layer (``MapSnapshot.cost``: ramp, lethal, unknown) under each pose's
centre, for the inflation critic. ``clear_padding`` finds how deep inside its padding the robot already stands (the
controller never lets a rollout go deeper), and ``count_hits`` counts the poses of each rollout that touch at a
given padding (the padding-escape critic's measure of how long a rollout stays inside).

The window itself (crop, cost crop, next-occupied table, distance transform) is built in one compiled pass; the
distance transform is exact (integer squared distances, one rounding to float32), so a window is the same bytes
every time it is built from the same map, which OpenCV's default IPP path did not guarantee.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from ..mapping.hits import HitPoints
from ..mapping.snapshot import OCCUPIED, UNKNOWN, MapSnapshot
from .window_build import FAR_M, UNKNOWN_COST, _build_window, _distance_transform  # noqa: F401



@dataclass(frozen=True)
class ObstacleWindow:
    """Occupied cells around the robot, with their distance transform, in one consistent crop.

    ``occ[iy, ix]`` (uint8 0/1) and ``dist_m`` (float32, centre-to-centre distance to the nearest occupied cell)
    cover x in [origin_x_m, origin_x_m + width*res), the same for y; cells outside the map count as free (or as
    occupied with ``unknown_is_obstacle``). ``next_occ[iy, ix]`` is the first occupied column >= ix in row iy
    (``width`` if none), so the exact test visits only the occupied cells under a footprint, not every cell.
    """
    occ: np.ndarray
    dist_m: np.ndarray
    origin_x_m: float
    origin_y_m: float
    resolution_m: float
    next_occ: np.ndarray | None = None
    cost: np.ndarray | None = None      # uint8 planner cost in the same crop (255 = unknown / beyond the map)
    point_start: np.ndarray | None = None   # int64 (H*W+1): cell iy*W+ix's points are point_uv[start[c]:start[c+1]]
    point_uv: np.ndarray | None = None      # float64 (M, 2): points in window cell units (x, y); a cell with points
                                            # is that many points, not a square (see ``around``)

    def __post_init__(self) -> None:
        if self.next_occ is None:
            object.__setattr__(self, "next_occ", next_occupied(self.occ))
        if self.cost is None:
            object.__setattr__(self, "cost", np.zeros(self.occ.shape, dtype=np.uint8))
        if self.point_start is None:
            object.__setattr__(self, "point_start", np.zeros(self.occ.size + 1, dtype=np.int64))
        if self.point_uv is None:
            object.__setattr__(self, "point_uv", np.zeros((0, 2)))

    @property
    def points(self) -> tuple[np.ndarray, np.ndarray]:
        """(point_start, point_uv), the kernels' arguments."""
        return self.point_start, self.point_uv

    @classmethod
    def around(cls, snapshot: MapSnapshot, x_m: float, y_m: float, radius_m: float,
               unknown_is_obstacle: bool = False, use_points: bool = True,
               body: tuple[float, float, float] | None = None) -> "ObstacleWindow":
        """The window of cells within ``radius_m`` (a square). With ``use_points`` and the snapshot's ``hits``,
        the returns replace the cells they explain: a cell holding a measured point, or the point the grid marked
        for it, is no longer a square; every cell holding measured points (of the newest revolution that put
        points there, and any point no later revolution could see: mapping/hits.py's ``last_look``) is those
        points. Cells no return explains (beyond the points' memory, unknown) stay squares. ``body`` (half length,
        half width, yaw): returns inside that rectangle round (x_m, y_m) are no obstacle (they still explain their
        cells): the robot cannot stand in a wall it does not touch."""
        geo = snapshot.geometry
        res = geo.resolution_m
        r = int(math.ceil(radius_m / res)) + 1
        cy, cx = geo.cell_of(x_m, y_m)
        y0, x0 = cy - r, cx - r
        size = 2 * r + 1
        occ = np.empty((size, size), dtype=np.uint8)
        cost = np.empty((size, size), dtype=np.uint8)
        nxt = np.empty((size, size + 1), dtype=np.int32)
        dist = np.empty((size, size), dtype=np.float32)
        hits = snapshot.hits if use_points and snapshot.hits is not None else HitPoints.empty()
        ox, oy = geo.origin_x_m + x0 * res, geo.origin_y_m + y0 * res
        start = np.zeros(size * size + 1, dtype=np.int64)
        inside = None
        if body is not None and len(hits):
            inside = _in_rectangle(hits.xy_m, x_m, y_m, body)
        ring = _stale_rings(hits, inside, x_m, y_m, body, radius_m + 2 * res)
        uv = np.empty((len(hits) + len(ring), 2))
        _build_window(snapshot.tri, snapshot.cost, y0, x0, bool(unknown_is_obstacle), np.float32(res), occ, cost,
                      nxt, dist, hits.xy_m, hits.mark_xy_m, hits.rev, hits.last_look, ox, oy, res, start, uv,
                      float(hits.support_m), int(hits.support_points), inside, ring)
        return cls(occ=occ, dist_m=dist, origin_x_m=ox, origin_y_m=oy, resolution_m=res, next_occ=nxt, cost=cost,
                   point_start=start, point_uv=uv[:start[-1]])

    def unexplained_as_centres(self) -> "ObstacleWindow":
        """This window with each occupied cell that no return explains (a square) replaced by one point at its
        centre: the benefit of the doubt, half a cell, for a test that refuses only on what was measured
        (control/passage.py). The distance transform stays: it bounds the points as it bounded the squares."""
        counts = np.diff(self.point_start)
        added = (self.occ.ravel() != 0) & (counts == 0)
        if not added.any():
            return self
        before = np.cumsum(added) - added                       # points added in the cells before each cell
        start = self.point_start.copy()
        start[1:] += np.cumsum(added)
        uv = np.empty((start[-1], 2))
        cell_of_point = np.repeat(np.arange(counts.size), counts)
        uv[np.arange(len(self.point_uv)) + before[cell_of_point]] = self.point_uv
        cells = np.flatnonzero(added)
        w = self.occ.shape[1]
        uv[start[cells], 0] = cells % w + 0.5
        uv[start[cells], 1] = cells // w + 0.5
        return ObstacleWindow(occ=self.occ, dist_m=self.dist_m, origin_x_m=self.origin_x_m,
                              origin_y_m=self.origin_y_m, resolution_m=self.resolution_m, next_occ=self.next_occ,
                              cost=self.cost, point_start=start, point_uv=uv)

    def distance_at(self, x_m: float, y_m: float) -> float:
        """The distance transform at the cell holding the point (FAR_M beyond the window)."""
        ix = int(math.floor((x_m - self.origin_x_m) / self.resolution_m))
        iy = int(math.floor((y_m - self.origin_y_m) / self.resolution_m))
        h, w = self.dist_m.shape
        return float(self.dist_m[iy, ix]) if 0 <= iy < h and 0 <= ix < w else FAR_M

    def far_from_obstacles(self, xs: np.ndarray, ys: np.ndarray, radius_m: float) -> np.ndarray:
        """Vectorised sufficient test: True where no occupied square can be within ``radius_m`` of the point
        (its cell's distance transform, less both half-diagonals, exceeds it); False means "check exactly"."""
        res = self.resolution_m
        ix = np.floor((np.asarray(xs) - self.origin_x_m) / res).astype(np.int64)
        iy = np.floor((np.asarray(ys) - self.origin_y_m) / res).astype(np.int64)
        h, w = self.dist_m.shape
        inside = (ix >= 0) & (iy >= 0) & (ix < w) & (iy < h)
        d = np.where(inside, self.dist_m[np.clip(iy, 0, h - 1), np.clip(ix, 0, w - 1)], -np.inf)
        return d - res * math.sqrt(2.0) > radius_m

    def circles_blocked(self, xs: np.ndarray, ys: np.ndarray, radius_m: float) -> np.ndarray:
        """``~circle_clear`` at each point, after the ``far_from_obstacles`` pre-test (float32, as numpy computes
        it), in one compiled pass: the same answers as running the two, point by point."""
        xs = np.ascontiguousarray(xs, dtype=np.float64)
        ys = np.ascontiguousarray(ys, dtype=np.float64)
        out = np.zeros(xs.shape[0], dtype=np.bool_)
        _circles_blocked(self.occ, self.next_occ, self.point_start, self.point_uv, self.dist_m, self.origin_x_m,
                         self.origin_y_m, self.resolution_m, xs, ys, float(radius_m), out)
        return out

    def circle_clear(self, x_m: float, y_m: float, radius_m: float) -> bool:
        """True if no occupied square comes within ``radius_m`` of the point (exact point-to-square distance)."""
        res = self.resolution_m
        if self.distance_at(x_m, y_m) - res * math.sqrt(2.0) > radius_m:
            return True          # the nearest occupied centre is that far from the cell: no square is closer
        return bool(_circle_clear(self.occ, self.next_occ, self.point_start, self.point_uv,
                                  (x_m - self.origin_x_m) / res, (y_m - self.origin_y_m) / res, radius_m / res))


RING_DIRECTIONS = np.stack([np.cos(np.arange(8) * math.pi / 4), np.sin(np.arange(8) * math.pi / 4)], axis=1)


def _in_rectangle(xy: np.ndarray, x_m: float, y_m: float, body: tuple[float, float, float]) -> np.ndarray:
    """Which points lie inside the rectangle (half length, half width, yaw) centred at (x_m, y_m)."""
    a, b, yaw = body
    dx, dy = xy[:, 0] - x_m, xy[:, 1] - y_m
    c, s = math.cos(yaw), math.sin(yaw)
    return (np.abs(c * dx + s * dy) < a) & (np.abs(-s * dx + c * dy) < b)


def _stale_rings(hits: HitPoints, inside: np.ndarray | None, x_m: float, y_m: float,
                 body: tuple[float, float, float] | None, reach_m: float) -> np.ndarray:
    """(R, 2): 8 points at ``hits.stale_margin_m`` round each stale point within ``reach_m`` (a square) of
    (x_m, y_m) that is an obstacle here (not inside ``body``), less those inside ``body``: a stale point counts
    that much bigger (mapping/hits.py, "Stale points"). An octagon of points: a straight edge comes no nearer the
    point than 0.92 of the margin, and the kernels stay as they are."""
    if hits.stale_margin_m <= 0 or not len(hits):
        return np.zeros((0, 2))
    use = hits.stale & (np.abs(hits.xy_m[:, 0] - x_m) <= reach_m) & (np.abs(hits.xy_m[:, 1] - y_m) <= reach_m)
    if inside is not None:
        use &= ~inside
    if not use.any():
        return np.zeros((0, 2))
    ring = (hits.xy_m[use][:, None, :] + hits.stale_margin_m * RING_DIRECTIONS[None]).reshape(-1, 2)
    return ring if body is None else ring[~_in_rectangle(ring, x_m, y_m, body)]


@numba.njit(cache=True, nogil=True)
def _circle_clear(occ, nxt, ps, puv, px, py, radius):  # pragma: no cover - compiled
    """In cell units: no occupied square (visited through ``nxt``) within ``radius`` of (px, py); a cell with
    points counts by its points."""
    r = int(math.ceil(radius)) + 1
    h, w = occ.shape
    y0, y1 = max(int(py) - r, 0), min(int(py) + r + 1, h)
    x0, x1 = max(int(px) - r, 0), min(int(px) + r + 1, w)
    for iy in range(y0, y1):
        dy = max(abs(iy + 0.5 - py) - 0.5, 0.0)
        if dy > radius:
            continue
        ix = nxt[iy, x0]
        while ix < x1:
            dx = max(abs(ix + 0.5 - px) - 0.5, 0.0)
            if math.sqrt(dx * dx + dy * dy) <= radius:
                c = iy * w + ix
                if ps[c + 1] == ps[c]:
                    return False
                for j in range(ps[c], ps[c + 1]):
                    if math.hypot(puv[j, 0] - px, puv[j, 1] - py) <= radius:
                        return False
            ix = nxt[iy, ix + 1]
    return True


@numba.njit(cache=True, nogil=True)
def _circles_blocked(occ, nxt, ps, puv, dist, ox, oy, res, xs, ys, radius, out):  # pragma: no cover - compiled
    """Per point: False when ``far_from_obstacles`` holds (its float32 arithmetic: numpy casts the Python floats
    to the float32 distance array's type), else ``not circle_clear`` (float64, FAR_M beyond the window)."""
    h, w = dist.shape
    margin = res * math.sqrt(2.0)
    margin32, radius32 = np.float32(margin), np.float32(radius)
    for i in range(xs.shape[0]):
        ix = int(math.floor((xs[i] - ox) / res))
        iy = int(math.floor((ys[i] - oy) / res))
        inside = ix >= 0 and iy >= 0 and ix < w and iy < h
        if inside and dist[iy, ix] - margin32 > radius32:
            out[i] = False
            continue
        d = np.float64(dist[iy, ix]) if inside else FAR_M
        if d - margin > radius:
            out[i] = False
        else:
            out[i] = not _circle_clear(occ, nxt, ps, puv, (xs[i] - ox) / res, (ys[i] - oy) / res, radius / res)


def next_occupied(occ: np.ndarray) -> np.ndarray:
    """int32 (H, W+1): for each row, the first occupied column at or after each column (W where none)."""
    h, w = occ.shape
    cols = np.where(occ != 0, np.arange(w, dtype=np.int32), np.int32(w))
    out = np.full((h, w + 1), w, dtype=np.int32)
    out[:, :w] = np.minimum.accumulate(cols[:, ::-1], axis=1)[:, ::-1]
    return out


@numba.njit(inline="always")
def _pose_hits(occ, nxt, ps, puv, ox, oy, res, px, py, c, s, a, b):  # pragma: no cover - compiled
    """Exact SAT test of one rectangle pose against every occupied cell under its bounding box; a cell with points
    touches only if one of its points lies inside the rectangle."""
    h = 0.5 * res
    ac, as_ = abs(c), abs(s)
    ex = a * ac + b * as_                  # rectangle's half-extent along grid x
    ey = a * as_ + b * ac                  # ... and grid y
    eu = a + h * (ac + as_)                # cell's extent projected on the robot's axes, plus the rectangle's
    ev = b + h * (ac + as_)
    x0 = int(math.floor((px - ex - h - ox) / res))
    x1 = int(math.floor((px + ex + h - ox) / res))
    y0 = int(math.floor((py - ey - h - oy) / res))
    y1 = int(math.floor((py + ey + h - oy) / res))
    hh, ww = occ.shape
    if x0 < 0 or y0 < 0 or x1 >= ww or y1 >= hh:
        return True                        # beyond the window: never happens with a well-sized window; be safe
    for iy in range(y0, y1 + 1):
        dy = oy + (iy + 0.5) * res - py
        if abs(dy) > h + ey:
            continue
        ix = nxt[iy, x0]
        while ix <= x1:
            dx = ox + (ix + 0.5) * res - px
            if abs(dx) <= h + ex and abs(dx * c + dy * s) <= eu and abs(-dx * s + dy * c) <= ev:
                k = iy * ww + ix
                if ps[k + 1] == ps[k]:
                    return True
                for j in range(ps[k], ps[k + 1]):
                    qx = ox + puv[j, 0] * res - px
                    qy = oy + puv[j, 1] * res - py
                    if abs(qx * c + qy * s) <= a and abs(-qx * s + qy * c) <= b:
                        return True
            ix = nxt[iy, ix + 1]
    return False


@numba.njit(cache=True, nogil=True)
def first_collisions(xs, ys, yaws, occ, nxt, ps, puv, dist_m, cost, ox, oy, res, a, b, first_hit, pose_dist,
                     pose_cost):  # pragma: no cover - compiled
    """For each rollout k: ``first_hit[k]`` = index of its first colliding pose (-1 if none),
    ``pose_dist[k, t]`` = the obstacle distance at pose t's centre (cell lookup; 0 from the first collision on) and
    ``pose_cost[k, t]`` = the planner cost byte there (255 from the first collision on)."""
    k_n, t_n = xs.shape
    hh, ww = occ.shape
    half_diag = res * math.sqrt(0.5)
    far = math.sqrt(a * a + b * b) + 2.0 * half_diag       # beyond this, no cell can touch the rectangle
    near = min(a, b) - 2.0 * half_diag                      # within this, every point of the nearest occupied
                                                            # cell is inside it (one half-diagonal vetoed clear
                                                            # poses beside a cell of points: up to 3.5 cm off)
    for k in range(k_n):
        first_hit[k] = -1
        for t in range(t_n):
            pose_dist[k, t] = 0.0
            pose_cost[k, t] = UNKNOWN_COST
            px = xs[k, t]
            py = ys[k, t]
            ix = int(math.floor((px - ox) / res))
            iy = int(math.floor((py - oy) / res))
            if ix < 0 or iy < 0 or ix >= ww or iy >= hh:
                first_hit[k] = t
                break
            d = dist_m[iy, ix]
            pose_dist[k, t] = d
            pose_cost[k, t] = cost[iy, ix]
            if d > far:
                continue
            if d < near or _pose_hits(occ, nxt, ps, puv, ox, oy, res, px, py, math.cos(yaws[k, t]),
                                      math.sin(yaws[k, t]), a, b):
                first_hit[k] = t
                pose_dist[k, t] = 0.0
                pose_cost[k, t] = UNKNOWN_COST
                break
        if first_hit[k] >= 0:
            for t in range(first_hit[k] + 1, t_n):
                pose_dist[k, t] = 0.0
                pose_cost[k, t] = UNKNOWN_COST


@dataclass(frozen=True)
class RolloutScan:
    first_hit: np.ndarray     # (K,) int64: index of the first colliding pose, -1 if none
    dist_m: np.ndarray        # (K, T) float64: centre-to-nearest-obstacle distance (0 from the first hit on)
    cost: np.ndarray          # (K, T) uint8: planner cost under the centre (255 from the first hit on)


def scan_rollouts(window: ObstacleWindow, xs: np.ndarray, ys: np.ndarray, yaws: np.ndarray, half_length_m: float,
                  half_width_m: float) -> RolloutScan:
    """The exact collision pass over rollouts shaped (K, T), with the per-pose distance and cost lookups."""
    k = xs.shape[0]
    first_hit = np.empty(k, dtype=np.int64)
    pose_dist = np.empty(xs.shape, dtype=np.float64)
    pose_cost = np.empty(xs.shape, dtype=np.uint8)
    first_collisions(np.ascontiguousarray(xs), np.ascontiguousarray(ys), np.ascontiguousarray(yaws), window.occ,
                     window.next_occ, window.point_start, window.point_uv, window.dist_m, window.cost, window.origin_x_m, window.origin_y_m,
                     window.resolution_m, half_length_m, half_width_m, first_hit, pose_dist, pose_cost)
    return RolloutScan(first_hit, pose_dist, pose_cost)


def check_rollouts(window: ObstacleWindow, xs: np.ndarray, ys: np.ndarray, yaws: np.ndarray, half_length_m: float,
                   half_width_m: float) -> tuple[np.ndarray, np.ndarray]:
    """(first_hit (K,) int64, per-pose centre obstacle distance (K, T) float64) for rollouts shaped (K, T)."""
    scan = scan_rollouts(window, xs, ys, yaws, half_length_m, half_width_m)
    return scan.first_hit, scan.dist_m


@numba.njit(cache=True, nogil=True)
def _count_hits(xs, ys, yaws, rows, occ, nxt, ps, puv, dist_m, ox, oy, res, a, b, out):  # pragma: no cover
    hh, ww = occ.shape
    far = math.sqrt(a * a + b * b) + 2.0 * res * math.sqrt(0.5)    # as in first_collisions: beyond, no cell touches
    for j in range(rows.shape[0]):
        k = rows[j]
        n = 0
        for t in range(xs.shape[1]):
            ix = int(math.floor((xs[k, t] - ox) / res))
            iy = int(math.floor((ys[k, t] - oy) / res))
            if 0 <= ix < ww and 0 <= iy < hh and dist_m[iy, ix] > far:
                continue
            if _pose_hits(occ, nxt, ps, puv, ox, oy, res, xs[k, t], ys[k, t], math.cos(yaws[k, t]),
                          math.sin(yaws[k, t]), a, b):
                n += 1
        out[j] = n


def count_hits(window: ObstacleWindow, xs: np.ndarray, ys: np.ndarray, yaws: np.ndarray, rows: np.ndarray,
               half_length_m: float, half_width_m: float) -> np.ndarray:
    """For the rollouts ``rows``: how many of their poses touch an obstacle at these half-extents (every pose is
    tested, no early exit; a pose the distance transform puts beyond reach of every cell counts as clear, as in
    ``first_collisions``). (len(rows),) int64."""
    rows = np.ascontiguousarray(rows, dtype=np.int64)
    out = np.zeros(len(rows), dtype=np.int64)
    _count_hits(np.ascontiguousarray(xs), np.ascontiguousarray(ys), np.ascontiguousarray(yaws), rows, window.occ,
                window.next_occ, window.point_start, window.point_uv, window.dist_m, window.origin_x_m, window.origin_y_m, window.resolution_m, half_length_m,
                half_width_m, out)
    return out


def clear_padding(window: ObstacleWindow, x_m: float, y_m: float, yaw_rad: float, half_length_m: float,
                  half_width_m: float, levels_m: tuple[float, ...]) -> float | None:
    """The first of ``levels_m`` (tried in the order given, largest first) at which the rectangle, padded by that
    much on every side (negative shrinks it), touches nothing at this pose; None if it touches at every level."""
    for pad in levels_m:
        if not pose_collides(window, x_m, y_m, yaw_rad, half_length_m + pad, half_width_m + pad):
            return float(pad)
    return None


def pose_collides(window: ObstacleWindow, x_m: float, y_m: float, yaw_rad: float, half_length_m: float,
                  half_width_m: float) -> bool:
    """The exact test for one pose (no distance shortcut)."""
    return bool(_pose_hits_py(window.occ, window.next_occ, window.point_start, window.point_uv, window.origin_x_m,
                              window.origin_y_m, window.resolution_m, x_m, y_m, math.cos(yaw_rad), math.sin(yaw_rad),
                              half_length_m, half_width_m))


@numba.njit(cache=True)
def _pose_hits_py(occ, nxt, ps, puv, ox, oy, res, px, py, c, s, a, b):  # pragma: no cover - compiled
    return _pose_hits(occ, nxt, ps, puv, ox, oy, res, px, py, c, s, a, b)


def warm_up() -> None:
    """Compile (or load from numba's on-disk cache) the footprint kernels; call once at start-up."""
    occ = np.zeros((9, 9), dtype=np.uint8)
    occ[0, 0] = 1
    window = ObstacleWindow(occ=occ, dist_m=np.zeros((9, 9), np.float32), origin_x_m=0.0, origin_y_m=0.0,
                            resolution_m=0.05)
    xs = np.full((1, 1), 0.2)
    check_rollouts(window, xs, xs, xs, 0.05, 0.05)
    count_hits(window, xs, xs, xs, np.zeros(1, np.int64), 0.05, 0.05)
    window.circle_clear(0.2, 0.2, 0.05)
    pose_collides(window, 0.2, 0.2, 0.0, 0.05, 0.05)
