"""Does the path ahead go through a gap the padded footprint cannot pass? (the autonomy's quick refusal)

Why: the planner's lethal radius comes from ``RobotGeometry.passable_width_m`` on a 5 cm grid, so an opening a few
centimetres narrower than the body plus twice the footprint padding (0.58 + 2 x 0.02 m) can still look open to
A*, the reachability field and the explorers, while DWA, testing the exact rectangle against the returns
themselves (control/footprint.py), never lets the robot in. Without this check the robot stalls at such a door
through its recoveries and the progress timeout, goal after goal. With it, the goal fails within a few seconds
of the robot coming near, and the explorer (which blacklists a failed goal) moves on.

The test is the controller's own obstacle model (``ObstacleWindow``: the latest revolutions' points where they
explain a cell, squares elsewhere) and a necessary condition of its footprint test: the padded rectangle contains
the disc of radius min(half length, half width) + padding around its centre, so wherever that disc touches an
obstacle the rectangle collides at every heading (the disc used is a little smaller: ``disc_radius_m``). Centres
are tried on an ``across_m`` lattice within ``slack_m`` of the path (A*'s cell-centre path may run a cell off a
door's middle); the path is passable only if a chain of clear centres, each next to the last, runs from the
robot's end of that band to its far end. A row of the band with no centre reachable that way is a barrier: the
footprint cannot pass there at any heading, so it never refuses what DWA at nominal padding would pass.

Nothing here reads a clock; the confirmation count and the memory of refused barriers are the autonomy's.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import cv2
import numpy as np

from ..config import positive
from ..mapping.snapshot import MapSnapshot
from ..robot import RobotGeometry
from .footprint import ObstacleWindow


@dataclass(frozen=True)
class PassageConfig:
    """TOML ``[autonomy.passage]``: the quick refusal of gaps narrower than the padded footprint."""
    enabled: bool = True            # false: no quick refusal (DWA and the recoveries decide alone)
    ahead_m: float = 1.5            # the path is checked this far ahead of the robot (inside the points' memory)
    near_m: float = 1.0             # a barrier counts only this close to the robot (its returns are fresh there)
    lattice_m: float = 0.02         # the path ahead is sampled at this spacing (the band's rows) ...
    across_m: float = 0.01          # ... and centres are tried on a lattice this fine ...
    slack_m: float = 0.10           # ... up to this far either side of the path
    seed_m: float = 0.15            # the band's first this-long stretch seeds the chain (the robot's end)
    confirmations: int = 3          # replans in a row that see a barrier before the goal fails
    recall_m: float = 0.30          # a later path within this of a refused barrier fails on one sighting
    margin_m: float = 0.01          # the disc is the body's half width plus this (see ``disc_radius_m``)

    def __post_init__(self) -> None:
        for name in ("ahead_m", "near_m", "lattice_m", "across_m", "seed_m", "recall_m"):
            positive(name, getattr(self, name))
        if self.slack_m < 0 or self.margin_m < 0:
            raise ValueError(f"slack_m and margin_m must be >= 0 (got {self.slack_m}, {self.margin_m})")
        if self.confirmations < 1:
            raise ValueError(f"confirmations must be >= 1 (got {self.confirmations})")


def disc_radius_m(robot: RobotGeometry, config: PassageConfig) -> float:
    """The disc the check tries: the body's inscribed half width plus ``margin_m`` (1 cm, half the 2 cm footprint
    padding). Why not the full padding: the points are noisy (1.5 cm per beam, about 1 cm after the median of
    three), and the nearest of a jamb's points lies about 2 cm inside its face, so a 0.66 m door measures about
    0.62 m in the points, and DWA itself passes it only after the padding ladder has let the robot 1 cm into its
    padding. With 1 cm, a door of body + 2 x padding (0.62 m, about 0.58 m in the points) is refused and a 0.66 m
    one keeps a centimetre of margin."""
    return 0.5 * min(robot.length_m, robot.width_m) + config.margin_m


@dataclass(frozen=True)
class Barrier:
    """Where the band along the path is cut: the path point (odom, m) and its arc length from the robot."""
    x_m: float
    y_m: float
    along_m: float


def path_ahead(path_xy_m: np.ndarray, x_m: float, y_m: float, ahead_m: float, step_m: float,
               stop_short_m: float = 0.0) -> np.ndarray:
    """(n, 2) points every ``step_m`` along the path, from its point nearest (x, y) for ``ahead_m``, ending
    ``stop_short_m`` before the path's end (a goal counts as reached that far off, and may lie near a wall)."""
    xy = np.asarray(path_xy_m, dtype=np.float64)
    if len(xy) < 2:
        return xy.copy()
    seg = np.hypot(*np.diff(xy, axis=0).T)
    s = np.concatenate(([0.0], np.cumsum(seg)))
    dense_s = np.arange(0.0, s[-1] - stop_short_m + 1e-9, step_m)
    if len(dense_s) == 0:
        return xy[:0].copy()
    dense = np.column_stack((np.interp(dense_s, s, xy[:, 0]), np.interp(dense_s, s, xy[:, 1])))
    i0 = int(np.argmin(np.hypot(dense[:, 0] - x_m, dense[:, 1] - y_m)))
    return dense[i0:i0 + int(round(ahead_m / step_m)) + 1]


def find_barrier(window: ObstacleWindow, path_xy_m: np.ndarray, x_m: float, y_m: float, radius_m: float,
                 config: PassageConfig = PassageConfig(), stop_short_m: float = 0.0) -> Barrier | None:
    """The first place along the path ahead where no chain of centres clear by ``radius_m`` gets through, or None
    (passable, or nothing to say: the robot's own end of the band is blocked, e.g. it stands inside its padding).

    The band is every ``across_m`` lattice point within ``slack_m`` of the path ahead (in odom, so a sharp turn of
    a pruned path into a side door is one region, not two mismatched strips); each belongs to the row of its
    nearest path point. Chains are 8-connected runs of clear centres from the first ``seed_m`` of rows."""
    c = config
    pts = path_ahead(path_xy_m, x_m, y_m, c.ahead_m, c.lattice_m, stop_short_m)
    if len(pts) < 3:
        return None
    step = c.across_m
    lo = pts.min(axis=0) - c.slack_m - step
    hi = pts.max(axis=0) + c.slack_m + step
    nx, ny = (int(v) for v in np.ceil((hi - lo) / step))
    pix = np.round((pts - lo) / step - 0.5).astype(np.int32)
    thick = np.zeros((ny, nx), dtype=np.uint8)                     # a superset of the band, drawn thick
    cv2.polylines(thick, [pix.reshape(-1, 1, 2)], False, 1, thickness=2 * int(math.ceil(c.slack_m / step)) + 3)
    iy, ix = np.nonzero(thick)
    cx, cy = lo[0] + (ix + 0.5) * step, lo[1] + (iy + 0.5) * step
    d2 = (cx[:, None] - pts[None, :, 0]) ** 2 + (cy[:, None] - pts[None, :, 1]) ** 2
    nearest = np.argmin(d2, axis=1)
    inside = d2[np.arange(len(nearest)), nearest] <= c.slack_m ** 2
    band = np.zeros((ny, nx), dtype=bool)
    band[iy[inside], ix[inside]] = True
    row = np.full((ny, nx), -1, dtype=np.int64)
    row[iy[inside], ix[inside]] = nearest[inside]
    free = np.zeros(band.shape, dtype=bool)
    free[band] = ~window.circles_blocked(cx[inside], cy[inside], radius_m)
    seed_rows = max(1, int(round(c.seed_m / c.lattice_m)))
    seeds = free & (row >= 0) & (row < seed_rows)
    if not seeds.any():
        return None                                   # the robot's end is blocked itself: not this check's call
    _, labels = cv2.connectedComponents(free.astype(np.uint8), connectivity=8)
    reached = np.isin(labels, np.unique(labels[seeds])) & free
    rows_reached = np.zeros(len(pts), dtype=bool)
    rows_reached[np.unique(row[reached])] = True
    rows_banded = np.zeros(len(pts), dtype=bool)
    rows_banded[np.unique(row[band])] = True
    if rows_reached[-1]:
        return None
    cut = np.flatnonzero(rows_banded & ~rows_reached & (np.arange(len(pts)) >= seed_rows))
    i = int(cut[0]) if cut.size else len(pts) - 1
    return Barrier(float(pts[i, 0]), float(pts[i, 1]), i * c.lattice_m)


def check_path(snapshot: MapSnapshot, path_xy_m: np.ndarray, x_m: float, y_m: float, radius_m: float,
               config: PassageConfig = PassageConfig(), unknown_is_obstacle: bool = False,
               stop_short_m: float = 0.0, also_from: tuple[tuple[float, float], ...] = ()) -> Barrier | None:
    """``find_barrier`` on the controller's obstacle model around the robot, counting only barriers within
    ``near_m`` of it. Cells no return explains count as their centre point, not their square: a jamb seen from
    behind (its face hidden) is a square up to half a cell into the door, and a door refused on that doubt stays
    refused for the run (side door 0.66 m at 10 deg: the right jamb's square cut the band three replans in a
    row while the robot turned below the door). ``also_from``: points of the path the band also starts from
    (turn leads' turn points, ``Path.extra["turns"]``): such a path backs off from near the door to its turn
    point first (planning/lead_in.py), so the door lay beyond ``ahead_m`` of the robot along it, and a 0.60 m
    corner door, seen from 0.3 m, was tried through 6 recoveries and 82 s instead of refused in 6. From a turn point
    the band runs on to ``near_m`` past the robot's own distance from it (the door lies 1.6-1.9 m beyond a corner
    door's turn point, past ``ahead_m``: the 0.60 m door was tried for 76 s)."""
    for sx, sy in ((x_m, y_m), *also_from):
        ahead_m = max(config.ahead_m, math.hypot(sx - x_m, sy - y_m) + config.near_m)
        mine = config if ahead_m == config.ahead_m else dataclasses.replace(config, ahead_m=ahead_m)
        reach = ahead_m + radius_m + config.slack_m + 2 * snapshot.geometry.resolution_m
        window = ObstacleWindow.around(snapshot, sx, sy, reach, unknown_is_obstacle).unexplained_as_centres()
        barrier = find_barrier(window, path_xy_m, sx, sy, radius_m, mine, stop_short_m)
        if barrier is not None and math.hypot(barrier.x_m - x_m, barrier.y_m - y_m) <= config.near_m:
            return barrier
    return None


def passes_near(path_xy_m: np.ndarray, points: list[Barrier], within_m: float) -> Barrier | None:
    """The first of ``points`` the path (its vertices and segments) comes within ``within_m`` of, or None."""
    xy = np.asarray(path_xy_m, dtype=np.float64)
    if not points or len(xy) == 0:
        return None
    a = xy[:-1] if len(xy) > 1 else xy
    b = xy[1:] if len(xy) > 1 else xy
    ab = b - a
    L2 = np.maximum((ab ** 2).sum(axis=1), 1e-12)
    for p in points:
        t = np.clip(((p.x_m - a[:, 0]) * ab[:, 0] + (p.y_m - a[:, 1]) * ab[:, 1]) / L2, 0.0, 1.0)
        d = np.hypot(a[:, 0] + t * ab[:, 0] - p.x_m, a[:, 1] + t * ab[:, 1] - p.y_m)
        if d.min() <= within_m:
            return p
    return None
