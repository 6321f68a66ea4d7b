"""Which of the 81 goal actions may be taken, all at once: the rule the runtime's ``dqn`` / ``hybrid`` explorers
and the training env share (the env hands this mask to the learner with every observation).

An action is valid when its goal point is
1. inside the grid and at least ``min_goal_distance_m`` from the robot (``outside`` / ``too_close``),
2. in known free space (``not_free``) outside the inflation (``lethal``): where the robot's centre may stand,
3. reachable: a finite path distance in the snapshot's ``reach_m`` (``unreachable``), and
4. informative: its information gain is at least ``min_info_gain_m2`` (``low_gain``).

Information gain: the unknown area a sensor standing at the goal would see, in m^2. ``info_rays`` rays are
walked from the goal's cell centre in steps of one cell from ``info_min_range_m`` to ``info_range_m``; a ray
stops at the first occupied cell (what lies behind a wall is hidden) and passes through free and unknown cells;
each unknown sample (outside the grid counts as unknown: the grid grows into it) adds the area of its annular
sector, ``d * (2 pi / info_rays) * step``. In an empty unknown world the gain tends to the sensor's annulus,
``pi (r_max^2 - r_min^2)``. One compiled call evaluates all 81 goals (about 81 x 24 x 80 cell lookups).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from ..mapping.snapshot import FREE, OCCUPIED, MapSnapshot
from .actions import ActionTable
from .config import PolicyConfig

REASONS = ("", "outside", "too_close", "not_free", "lethal", "unreachable", "low_gain")
VALID, OUTSIDE, TOO_CLOSE, NOT_FREE, LETHAL, UNREACHABLE, LOW_GAIN = range(7)
_REASON_NAMES = np.array(REASONS, dtype=object)      # code -> name, one vectorised lookup per decision
_REASON_NAMES.setflags(write=False)


@dataclass(frozen=True)
class Validity:
    goals_xy_m: np.ndarray     # (81, 2) goal points in the snapshot's frame
    reason: np.ndarray         # (81,) int8 code, 0 = valid (REASONS names them)
    gain_m2: np.ndarray        # (81,) information gain (0 where not computed: outside / too close)

    @property
    def mask(self) -> np.ndarray:
        return self.reason == VALID

    def reasons(self) -> tuple[str, ...]:
        return tuple(_REASON_NAMES[self.reason].tolist())


@numba.njit(cache=True, nogil=True)
def ray_tables(n_rays, r_min, r_max, res, width):  # pragma: no cover
    """Per (ray j, sample i): the sample's cell offset from the goal's cell, ``floor(0.5 + d cos(a) / res)``
    columns and ``floor(0.5 + d sin(a) / res)`` rows (the cell holding the point ``d`` along the ray from the
    cell's centre), as (dy, dx, flat = dy * width + dx), and each sample's annular-sector area ``d dth res``."""
    dth = 2.0 * math.pi / n_rays
    n_steps = int((r_max - r_min) / res) + 1
    while n_steps > 0 and r_min + (n_steps - 1) * res > r_max:
        n_steps -= 1
    dy = np.empty((n_rays, n_steps), np.int64)
    dx = np.empty((n_rays, n_steps), np.int64)
    flat = np.empty((n_rays, n_steps), np.int64)
    area = np.empty(n_steps, np.float64)
    for i in range(n_steps):
        area[i] = (r_min + i * res) * dth * res
    for j in range(n_rays):
        ca, sa = math.cos(j * dth), math.sin(j * dth)
        for i in range(n_steps):
            d = r_min + i * res
            dx[j, i] = int(math.floor(0.5 + d * ca / res))
            dy[j, i] = int(math.floor(0.5 + d * sa / res))
            flat[j, i] = dy[j, i] * width + dx[j, i]
    return dy, dx, flat, area


@numba.njit(cache=True, nogil=True, boundscheck=False)
def info_gain_kernel(tri, origin_x, origin_y, res, gx, gy, n_rays, r_min, r_max, out):  # pragma: no cover
    """``out[k]``: the information gain (m^2) of goal point (gx[k], gy[k]) (taken from its cell's centre).

    Integer stepping on precomputed offsets: one table build per call (24 x 76 entries), then one add and one
    byte load per sample; goals whose whole disc lies inside the grid skip the bounds tests, the others stop a
    ray at the grid's edge and add the rest of its samples as unknown (a ray from a cell inside the grid that
    has left it never re-enters it: the offsets are monotone along a ray). Goals outside the grid are walked
    sample by sample (unknown wherever outside)."""
    h, w = tri.shape
    dy, dx, flat, area = ray_tables(n_rays, r_min, r_max, res, w)
    n_steps = area.shape[0]
    reach = 0
    for j in range(n_rays):
        for i in range(n_steps):
            reach = max(reach, abs(dy[j, i]), abs(dx[j, i]))
    cells = tri.ravel()
    for k in range(gx.shape[0]):
        ix0 = int(math.floor((gx[k] - origin_x) / res))
        iy0 = int(math.floor((gy[k] - origin_y) / res))
        base = iy0 * w + ix0
        total = 0.0
        if iy0 - reach >= 0 and ix0 - reach >= 0 and iy0 + reach < h and ix0 + reach < w:
            for j in range(n_rays):
                for i in range(n_steps):
                    v = cells[base + flat[j, i]]
                    if v == OCCUPIED:
                        break
                    if v != FREE:
                        total += area[i]
        else:
            centre_inside = 0 <= iy0 < h and 0 <= ix0 < w
            for j in range(n_rays):
                for i in range(n_steps):
                    iy = iy0 + dy[j, i]
                    ix = ix0 + dx[j, i]
                    if ix < 0 or iy < 0 or ix >= w or iy >= h:
                        if not centre_inside:        # a ray from outside may still enter the grid
                            total += area[i]
                            continue
                        for rest in range(i, n_steps):
                            total += area[rest]
                        break
                    v = cells[iy * w + ix]
                    if v == OCCUPIED:
                        break
                    if v != FREE:
                        total += area[i]
        out[k] = total


def info_gain(snapshot: MapSnapshot, goals_xy_m: np.ndarray, config: PolicyConfig) -> np.ndarray:
    """Information gain (m^2) of each goal point (from its cell centre)."""
    return info_gain_on(snapshot.tri, snapshot.geometry, goals_xy_m, config)


def keep_level_m2(gain_when_chosen_m2: float, config: PolicyConfig) -> float:
    """The information gain below which a chosen goal counts as explored (the hybrid drops it, the training env
    ends the move): min(min_info_gain_m2, half its gain when chosen)."""
    return min(config.min_info_gain_m2, 0.5 * gain_when_chosen_m2)


def info_gain_on(tri: np.ndarray, geo, goals_xy_m: np.ndarray, config: PolicyConfig) -> np.ndarray:
    """``info_gain`` on a bare tri-state grid and its geometry (the training env's map between snapshots)."""
    iy, ix = geo.cells_of(np.asarray(goals_xy_m, np.float64).reshape(-1, 2))
    gx = geo.origin_x_m + (ix + 0.5) * geo.resolution_m
    gy = geo.origin_y_m + (iy + 0.5) * geo.resolution_m
    out = np.zeros(len(gx), np.float64)
    info_gain_kernel(np.ascontiguousarray(tri), geo.origin_x_m, geo.origin_y_m, geo.resolution_m, gx, gy,
                     config.info_rays, config.info_min_range_m, config.info_range_m, out)
    return out


def action_validity(snapshot: MapSnapshot, table: ActionTable, config: PolicyConfig) -> Validity:
    """Every action's validity for the robot at the snapshot's pose (see the module docstring)."""
    x, y = snapshot.robot_xy_m
    goals = table.goals_xy(x, y, snapshot.robot_yaw_rad)
    geo = snapshot.geometry
    iy, ix = geo.cells_of(goals)
    inside = (iy >= 0) & (ix >= 0) & (iy < geo.height) & (ix < geo.width)
    cy, cx = np.where(inside, iy, 0), np.where(inside, ix, 0)
    reason = np.zeros(len(goals), np.int8)
    far = np.hypot(table.offsets_m[:, 0], table.offsets_m[:, 1]) >= config.min_goal_distance_m
    free = snapshot.tri[cy, cx] == FREE
    lethal = snapshot.lethal[cy, cx]
    reachable = np.isfinite(snapshot.reach_m[cy, cx])
    gain = np.zeros(len(goals))
    look = inside & far & free & ~lethal & reachable
    if look.any():
        gain[look] = info_gain(snapshot, goals[look], config)
    # the first failing rule names the reason (reverse order of assignment: later writes win)
    reason[gain < config.min_info_gain_m2] = LOW_GAIN
    reason[~reachable] = UNREACHABLE
    reason[lethal] = LETHAL
    reason[~free] = NOT_FREE
    reason[~far] = TOO_CLOSE
    reason[~inside] = OUTSIDE
    return Validity(goals_xy_m=goals, reason=reason, gain_m2=gain)


def warm_up() -> None:
    """Compile the kernel before the first real decision."""
    tri = np.full((4, 4), FREE, np.uint8)
    info_gain_kernel(tri, 0.0, 0.0, 0.05, np.zeros(1), np.zeros(1), 4, 0.0, 0.1, np.zeros(1))
