"""A path's start that respects the robot's heading where it cannot turn: straight ahead or back to room first.

Why: A* plans from a cell, not a pose. Beside a wall (the circumscribed circle not clear: cost > 0 at the start) a
path that leaves at 60 degrees to the heading asks for a turn the body cannot make: the rear corner swings into the
wall on the turn's outside (3 cm from a wall, a forward arc turning away needs a radius of ~4.5 m to keep 1 cm).
DWA, scoring progress along that path, then creeps in place until the stall recovery, which backs or drives
0.5 m and comes back to the same spot (he_1605d751, ``frontier``, ``scan2d``: 75 s and ten recoveries at a 0.70 m
gap between a wall and a wall's end, walls at 29 degrees to the robot's grid, then the goal failed; the map stayed
at 0.92). Here, where the start's cost is > 0 and the path's first ``LOOK_M`` leave more than ``MAX_OFF_HEADING``
off the heading (either way), the path starts with a straight run along the heading, forward or back, to the
nearest cell of cost 0 (where the robot may turn in place) within ``PlannerConfig.heading_lead_m``, over cells the
planner may cross; the search goes on from there. Of the two directions, the shorter whole path wins; with neither
(a corridor narrower than the circumscribed circle, a wall ahead and behind) the path is left as it was. A path with
a turn lead (a corner door, lead_in.py) is left as it is too: it backs off to its turn point on purpose, and a lead
sent the robot round in circles before the door (the door sweep's corner door, 0.68 m at 10 degrees / 2.5 cm:
passed in 92 s without the lead, not in 120 s with it).
"""
from __future__ import annotations

import math

import numpy as np

from ..mapping.snapshot import GridGeometry

LOOK_M = 0.5                         # the path's direction: from the start to its point this far along
MAX_OFF_HEADING = math.radians(45)   # ... more than this off the heading (forward or reversed) asks for a turn
MIN_PATH_M = 0.3                     # shorter paths: the goal is at hand, no lead


def path_direction(xy: np.ndarray, look_m: float = LOOK_M) -> float | None:
    """The direction (rad) from a polyline's first point to its point ``look_m`` along it; None for a polyline
    shorter than ``MIN_PATH_M``."""
    seg = np.diff(xy, axis=0)
    lengths = np.hypot(seg[:, 0], seg[:, 1])
    total = float(lengths.sum())
    if total < MIN_PATH_M:
        return None
    run = np.cumsum(lengths)
    k = int(np.searchsorted(run, min(look_m, total)))
    k = min(k, len(lengths) - 1)
    before = run[k] - lengths[k]
    t = (min(look_m, total) - before) / max(lengths[k], 1e-12)
    p = xy[k] + t * seg[k]
    return math.atan2(p[1] - xy[0][1], p[0] - xy[0][0])


def off_heading(direction: float, yaw: float) -> float:
    """How far ``direction`` is from the heading, forward or reversed (0..pi/2)."""
    d = abs(math.remainder(direction - yaw, 2 * math.pi))
    return min(d, math.pi - d)


def wants_lead(cost: np.ndarray, geo: GridGeometry, start_xy, yaw: float, path_xy: np.ndarray) -> bool:
    """The start's cost is > 0 and the path leaves more than ``MAX_OFF_HEADING`` off the heading."""
    iy, ix = geo.cell_of(*start_xy)
    if not geo.contains(iy, ix) or cost[iy, ix] == 0:
        return False
    direction = path_direction(np.asarray(path_xy, dtype=np.float64))
    return direction is not None and off_heading(direction, yaw) > MAX_OFF_HEADING


def lead_points(lethal: np.ndarray, cost: np.ndarray, lut: np.ndarray, geo: GridGeometry, start_xy, yaw: float,
                max_m: float) -> list[tuple[float, float]]:
    """Per direction (ahead, behind): the nearest point on the heading's line, in steps of half a cell, whose cell
    has cost 0, every cell before it passable (not lethal, multiplier finite); none where the line meets a cell
    the planner may not cross first, or leaves the grid, within ``max_m``."""
    res = geo.resolution_m
    step = 0.5 * res
    out = []
    for sign in (1.0, -1.0):
        dx, dy = sign * math.cos(yaw), sign * math.sin(yaw)
        for k in range(1, int(max_m / step) + 1):
            x, y = start_xy[0] + k * step * dx, start_xy[1] + k * step * dy
            iy, ix = geo.cell_of(x, y)
            if not geo.contains(iy, ix) or lethal[iy, ix] or not math.isfinite(lut[cost[iy, ix]]):
                break
            if cost[iy, ix] == 0:
                out.append((x, y))
                break
    return out
