"""A* on the map stage's inflated grid: 8-connected, octile heuristic, cost-aware, bounded, pruned.

``plan(snapshot, start_xy, goal_xy, config, expired=None) -> Path`` or raises a ``PlanningFailure`` subclass
(``StartOccupied``, ``GoalOccupied``, ``NoPathFound``, ``PlannerTimedOut``; see failures.py). Exceptions rather
than result types because every caller handles "no path" in one place and the happy path stays a plain value.

Bounds: ``config.max_expansions`` always; time only through the caller's ``expired()`` callable (e.g.
``lambda: clock.now() > t_end`` in the app), polled every ``config.deadline_check_every`` expansions, so the
search itself never reads a clock and a replay plans exactly as the live run did.

The returned ``Path.xy_m`` starts at ``start_xy`` and ends at ``goal_xy`` exactly; between them are the centres
of the cells the pruning kept. ``Path.extra`` holds ``cost_m`` (the search cost: metres weighted by the cell
multipliers), ``length_m`` (of the returned polyline), ``expansions`` and ``cells`` (the unpruned length).
"""
from __future__ import annotations

import math
from typing import Callable

import numpy as np

from ..mapping.snapshot import GridGeometry, MapSnapshot
from ..messages import Path
from . import kernels
from .config import PlannerConfig
from . import heading_start
from .failures import GoalOccupied, NoPathFound, PlannerTimedOut, PlanningFailure, StartOccupied
from .lead_in import door_cells, lead_ins_and_entries

# Tie-break: inflate the heuristic by one part in a million so that, among equal-f nodes, the one nearer the goal
# is expanded first (far fewer expansions in open space); paths stay within 1e-6 of optimal.
TIE_BREAK = 1e-6
RAMP_TOP = 252          # MapSnapshot.cost: 0..252 ramp, 254 lethal, 255 unknown


def cost_lut(config: PlannerConfig) -> np.ndarray:
    """Multiplier per ``cost`` byte: the ramp, inf for lethal, unknown per config."""
    lut = np.full(256, math.inf, dtype=np.float64)
    lut[:RAMP_TOP + 1] = 1.0 + config.cost_weight * np.arange(RAMP_TOP + 1) / RAMP_TOP
    lut[253] = 1.0 + config.cost_weight      # unused by the contract; treated as the ramp's top
    if config.unknown_traversable:
        lut[255] = 1.0 + config.unknown_cost
    return lut


def _arrays(snapshot: MapSnapshot) -> tuple[np.ndarray, np.ndarray]:
    lethal = np.ascontiguousarray(snapshot.lethal, dtype=np.bool_)
    cost = np.ascontiguousarray(snapshot.cost, dtype=np.uint8)
    return lethal, cost


def _blocked_reason(lethal, cost, lut, geo: GridGeometry, cell: tuple[int, int]) -> str | None:
    iy, ix = cell
    if not geo.contains(iy, ix):
        return "outside_grid"
    if lethal[iy, ix] or cost[iy, ix] == 254:
        return "lethal"
    if lut[cost[iy, ix]] == math.inf:
        return "unknown"
    return None


def _escape_cell(lethal, cost, lut, geo: GridGeometry, xy: tuple[float, float], radius_m: float):
    """Nearest passable cell centre within ``radius_m`` of ``xy``, or None."""
    r = int(math.ceil(radius_m / geo.resolution_m))
    iy, ix = geo.cell_of(*xy)
    y0, y1 = max(iy - r, 0), min(iy + r + 1, geo.height)
    x0, x1 = max(ix - r, 0), min(ix + r + 1, geo.width)
    if y0 >= y1 or x0 >= x1:
        return None
    ys, xs = np.mgrid[y0:y1, x0:x1]
    ok = ~lethal[y0:y1, x0:x1] & np.isfinite(lut[cost[y0:y1, x0:x1]])
    cx = geo.origin_x_m + (xs + 0.5) * geo.resolution_m
    cy = geo.origin_y_m + (ys + 0.5) * geo.resolution_m
    d = np.hypot(cx - xy[0], cy - xy[1])
    d[~ok] = np.inf
    k = int(np.argmin(d))
    if not d.flat[k] <= radius_m:
        return None
    return int(ys.flat[k]), int(xs.flat[k])


class _Workspace:
    """Search buffers for one grid shape, reused across queries: fresh 5 MB arrays per query cost milliseconds in
    page faults alone. Only ``state`` needs clearing; the rest is written before it is read."""

    def __init__(self, shape: tuple[int, int]) -> None:
        self.shape = shape
        self.wp = shape[1] + 2
        n = (shape[0] + 2) * self.wp
        self.mult = np.empty(n, dtype=np.float64)
        self.g = np.empty(n, dtype=np.float64)
        self.parent = np.empty(n, dtype=np.int32)
        self.state = np.zeros(n, dtype=np.uint8)
        self.hkey = np.empty(n, dtype=np.float64)
        self.hcell = np.empty(n, dtype=np.int32)
        self.pos = np.empty(n, dtype=np.int32)
        self.size = np.zeros(1, dtype=np.int64)


class _Search:
    """One query's A* state, so the bounded loop can resume between deadline checks."""

    def __init__(self, ws: _Workspace, lethal, cost, lut, start: tuple[int, int], goal: tuple[int, int],
                 h_weight: float) -> None:
        self.ws = ws
        kernels.step_multipliers(lethal, cost, lut, ws.mult)
        ws.state.fill(0)
        self.start = (start[0] + 1) * ws.wp + start[1] + 1
        self.goal = (goal[0] + 1) * ws.wp + goal[1] + 1
        self.h_weight = h_weight
        ws.g[self.start] = 0.0
        ws.parent[self.start] = self.start
        ws.state[self.start] = 1
        ws.hkey[0] = 0.0
        ws.hcell[0] = self.start
        ws.pos[self.start] = 0
        ws.size[0] = 1
        self.expansions = 0

    def run(self, budget: int) -> int:
        ws = self.ws
        outcome, done = kernels.search(ws.mult, ws.wp, self.goal, self.h_weight, ws.g, ws.parent, ws.state,
                                       ws.hkey, ws.hcell, ws.pos, ws.size, budget)
        self.expansions += int(done)
        return int(outcome)

    def cells(self) -> np.ndarray:
        return kernels.read_path(self.ws.parent, self.start, self.goal, self.ws.wp)

    def cost_cells(self) -> float:
        return float(self.ws.g[self.goal])


class AStarPlanner:
    """``plan()`` with its search buffers kept between queries (one per thread; not thread-safe). The only state
    is memory: every query's result depends on its arguments alone."""

    def __init__(self, config: PlannerConfig = PlannerConfig()) -> None:
        self.config = config
        self._lut = cost_lut(config)
        self._ws: _Workspace | None = None

    def _workspace(self, shape: tuple[int, int]) -> _Workspace:
        if self._ws is None or self._ws.shape != shape:
            self._ws = _Workspace(shape)
        return self._ws

    def plan(self, snapshot: MapSnapshot, start_xy: tuple[float, float], goal_xy: tuple[float, float], *,
             expired: Callable[[], bool] | None = None, prefer_turns: tuple = (),
             start_yaw_rad: float | None = None, straight_in: bool = True) -> Path:
        """Shortest cost-weighted path from ``start_xy`` to ``goal_xy`` (odom metres) on ``snapshot``.
        ``prefer_turns``: a previous path's ``extra["turns"]`` (lead_in.py's turn leads, kept where they still
        serve); the path's own are in its ``extra["turns"]`` ((turn x, y, merge x, y), metres). With
        ``start_yaw_rad`` (the robot's heading) and ``heading_lead_m`` > 0, a start where the robot cannot turn
        may begin with a straight run along the heading (heading_start.py; ``extra["heading_lead"]``: its end).
        With the heading, a robot lined up on a turn-lead door's axis drives straight in (lead_in.py's
        ``_lined_up``) unless ``straight_in`` is False (the autonomy's choice after a recovery: that attempt failed,
        and the next comes in from the turn point)."""
        path = self._plan(snapshot, start_xy, goal_xy, expired, prefer_turns,
                          start_yaw_rad if straight_in else None)
        if start_yaw_rad is None or self.config.heading_lead_m <= 0 or path.extra["turns"]:
            return path              # a turn lead backs off to its own turn point on purpose (lead_in.py)
        if not heading_start.wants_lead(snapshot.cost, snapshot.geometry, start_xy, float(start_yaw_rad), path.xy_m):
            return path
        return self._heading_led(snapshot, start_xy, goal_xy, float(start_yaw_rad), expired, prefer_turns, path,
                                 straight_in)

    def _heading_led(self, snapshot: MapSnapshot, start_xy, goal_xy, yaw: float, expired, prefer_turns: tuple,
                     plain: Path, straight_in: bool = True) -> Path:
        """``plain`` with a straight run ahead or back first (heading_start.py): the shorter whole path of the two
        directions that have a lead point and a path on from it; ``plain`` where neither has."""
        lethal, cost = _arrays(snapshot)
        best = None
        for point in heading_start.lead_points(lethal, cost, self._lut, snapshot.geometry, start_xy, yaw,
                                               self.config.heading_lead_m):
            try:
                rest = self._plan(snapshot, point, goal_xy, expired, prefer_turns, yaw if straight_in else None)
            except PlanningFailure:
                continue
            total = math.hypot(point[0] - start_xy[0], point[1] - start_xy[1]) + rest.extra["length_m"]
            if best is None or total < best[0]:
                best = (total, point, rest)
        if best is None:
            return plain
        total, point, rest = best
        xy = np.vstack((np.array([start_xy], dtype=np.float64), rest.xy_m))
        xy.setflags(write=False)
        extra = dict(rest.extra, length_m=total, heading_lead=point)
        extra["expansions"] = rest.extra["expansions"] + plain.extra["expansions"]
        return Path(stamp_s=rest.stamp_s, xy_m=xy, extra=extra)

    def _plan(self, snapshot: MapSnapshot, start_xy: tuple[float, float], goal_xy: tuple[float, float],
              expired: Callable[[], bool] | None, prefer_turns: tuple, start_yaw_rad: float | None = None) -> Path:
        config, lut, geo = self.config, self._lut, snapshot.geometry
        lethal, cost = _arrays(snapshot)
        start_xy = (float(start_xy[0]), float(start_xy[1]))
        goal_xy = (float(goal_xy[0]), float(goal_xy[1]))
        s_cell, g_cell = geo.cell_of(*start_xy), geo.cell_of(*goal_xy)
        cells = dict(start_cell=s_cell, goal_cell=g_cell)

        search_start = s_cell
        reason = _blocked_reason(lethal, cost, lut, geo, s_cell)
        if reason is not None and config.start_escape_radius_m > 0 and reason != "outside_grid":
            search_start = _escape_cell(lethal, cost, lut, geo, start_xy, config.start_escape_radius_m) or s_cell
            if search_start != s_cell:
                reason = None
        if reason is not None:
            raise StartOccupied(f"start {start_xy} is in a {reason.replace('_', ' ')} cell {s_cell}",
                                reason=reason, **cells)
        reason = _blocked_reason(lethal, cost, lut, geo, g_cell)
        if reason is not None:
            raise GoalOccupied(f"goal {goal_xy} is in a {reason.replace('_', ' ')} cell {g_cell}",
                               reason=reason, **cells)

        search = _Search(self._workspace(lethal.shape), lethal, cost, lut, search_start, g_cell,
                         config.heuristic_weight * (1.0 + TIE_BREAK))
        self._run_bounded(search, expired, cells)
        path_cells = search.cells()
        vertices, entries, turns = path_cells, [], []
        if config.prune:
            tight = door_cells(path_cells, lethal, cost, config.prune_keep_cost, config.door_keep_cost)
            kept = kernels.prune_kept(path_cells, lethal, cost, lut, tight)
            cells_of = [(_to_cell_xy(geo, t[0], t[1]), _to_cell_xy(geo, t[2], t[3])) for t in prefer_turns]
            vertices, entries = lead_ins_and_entries(path_cells[kept], tight[kept], lethal, cost, lut,
                                                     config.lead_in_m, geo.resolution_m,
                                                     prefer_turns=tuple(cells_of) if config.turn_leads else None,
                                                     turns_out=turns, centre=config.centre_runs,
                                                     start=_start_cells(geo, start_xy, start_yaw_rad))
        path = _to_path(snapshot, vertices, len(path_cells), start_xy, goal_xy, search, s_cell != search_start)
        path.extra["entries"] = tuple((*_to_xy(geo, p), math.atan2(a[0], a[1])) for p, a in entries)
        path.extra["turns"] = tuple((*_to_xy(geo, t), *_to_xy(geo, m)) for t, m in turns)
        return path

    def _run_bounded(self, search: _Search, expired: Callable[[], bool] | None, cells: dict) -> None:
        config = self.config
        outcome = kernels.BUDGET
        while outcome == kernels.BUDGET:
            left = config.max_expansions - search.expansions
            if left <= 0:
                raise PlannerTimedOut(f"no path within {config.max_expansions} expansions",
                                      reason="max_expansions", expansions=search.expansions, **cells)
            if expired is not None and search.expansions > 0 and expired():
                raise PlannerTimedOut(f"deadline passed after {search.expansions} expansions", reason="deadline",
                                      expansions=search.expansions, **cells)
            outcome = search.run(min(left, config.deadline_check_every))
        if outcome == kernels.EXHAUSTED:
            raise NoPathFound(f"no path from {cells['start_cell']} to {cells['goal_cell']} "
                              f"({search.expansions} cells searched)", expansions=search.expansions, **cells)


def _start_cells(geo, start_xy, yaw_rad: float | None) -> tuple[np.ndarray, np.ndarray] | None:
    """The robot's position (float cells) and heading (a unit vector, iy, ix) for lead_in.py; None without a
    heading."""
    if yaw_rad is None:
        return None
    return _to_cell_xy(geo, *start_xy), np.array([math.sin(yaw_rad), math.cos(yaw_rad)])


def _to_cell_xy(geo, x_m: float, y_m: float) -> np.ndarray:
    """Odom metres to float cell coordinates (iy, ix) of the cell-centre lattice (lead_in.py's)."""
    return np.array([(y_m - geo.origin_y_m) / geo.resolution_m - 0.5,
                     (x_m - geo.origin_x_m) / geo.resolution_m - 0.5])


def _to_xy(geo, p: np.ndarray) -> tuple[float, float]:
    """Float cell coordinates (iy, ix) to odom metres."""
    return (float(geo.origin_x_m + (p[1] + 0.5) * geo.resolution_m),
            float(geo.origin_y_m + (p[0] + 0.5) * geo.resolution_m))


def plan(snapshot: MapSnapshot, start_xy: tuple[float, float], goal_xy: tuple[float, float],
         config: PlannerConfig = PlannerConfig(), *, expired: Callable[[], bool] | None = None) -> Path:
    """One-shot ``AStarPlanner(config).plan(...)``; keep an AStarPlanner to reuse its buffers in a loop."""
    return AStarPlanner(config).plan(snapshot, start_xy, goal_xy, expired=expired)


def _to_path(snapshot: MapSnapshot, vertices: np.ndarray, n_cells: int, start_xy, goal_xy,
             search: _Search, escaped: bool) -> Path:
    geo = snapshot.geometry
    centres = np.column_stack((geo.origin_x_m + (vertices[:, 1] + 0.5) * geo.resolution_m,
                               geo.origin_y_m + (vertices[:, 0] + 0.5) * geo.resolution_m))
    # Exact endpoints: the robot is not at its cell's centre, nor is the goal. An escaped start keeps the
    # free cell it escaped to as the first waypoint after the robot.
    inner = centres[0:-1] if escaped else centres[1:-1]
    xy = np.vstack((np.array([start_xy]), inner, np.array([goal_xy])))
    length = float(np.hypot(*np.diff(xy, axis=0).T).sum())
    extra = {"cost_m": search.cost_cells() * geo.resolution_m, "length_m": length,
             "expansions": search.expansions, "cells": int(n_cells)}
    xy.setflags(write=False)
    return Path(stamp_s=snapshot.stamp_s, xy_m=xy, extra=extra)


def warm_up() -> None:
    """Compile the kernels (cached on disk after the first process) so the first real query is fast."""
    lethal = np.zeros((4, 4), dtype=np.bool_)
    cost = np.zeros((4, 4), dtype=np.uint8)
    lut = cost_lut(PlannerConfig())
    s = _Search(_Workspace((4, 4)), lethal, cost, lut, (0, 0), (3, 3), 1.0)
    s.run(100)
    kernels.prune(s.cells(), lethal, cost, lut, PlannerConfig().prune_keep_cost)    # the argument plan() passes
