"""explore_lite (hrnr/m-explore v2.1.4, ``Explore::makePlan``) behind the explorer interface.

Faithful to the original, with its parameters from ``explore.launch`` (``ExploreLiteConfig``):

- frontiers from ``FrontierSearch::searchFrom`` (``explore_lite_search.py``), dropped when
  ``size * resolution < min_frontier_size`` (0.75 m);
- cost ``potential_scale * min_distance * resolution - gain_scale * size * resolution`` (3.0 and 1.0). The
  original's units quirk is kept: ``min_distance`` is already in metres and is multiplied by the resolution
  again, so at 5 cm a metre of distance weighs 0.15 against 0.05 per frontier cell (``distance_times_resolution``);
  ``orientation_scale`` is read and unused, as in the original;
- the goal is the centroid of the cheapest frontier not on the blacklist (|dx| and |dy| both under 5 cells);
- a timer at ``planner_frequency`` (0.33 Hz) replans; after any goal result it replans at once. The same goal
  (within 0.01 m) is not resent. Progress is a new goal or a smaller ``min_distance``; after ``progress_timeout``
  (30 s) without progress the goal is blacklisted and planning is redone at once;
- a failed goal (move_base ABORTED) is blacklisted; a pre-empted or reached one is not;
- it stops on no frontier or all frontiers blacklisted.

One change, shared by every explorer: the centroid goes through the goal adapter. A centroid the adapter
rejects (inside a wall, in unknown space) is what move_base would abort on, so it is blacklisted at once and
planning is redone, as the original does after the abort arrives. A map with no free cell yet means the map has
not arrived: the step waits (the ROS node waits for its costmap).
"""
from __future__ import annotations

import math

import cv2
import numpy as np

from ..mapping.snapshot import FREE, MapSnapshot
from ..messages import Done, Goal
from .base import Considered, check_outcome
from .blacklist import BoxBlacklist
from .config import ExploreConfig
from .explore_lite_search import FrontierSearch
from .goal_adapter import GoalAdapter
from .termination import TerminationMonitor

NAME = "explore-lite"


def frontier_costs(stats: np.ndarray, resolution_m: float, potential_scale: float, gain_scale: float,
                   distance_times_resolution: bool) -> np.ndarray:
    """``FrontierSearch::frontierCost`` for every row of ``FrontierSearch.search``'s stats."""
    distance = stats[:, 3] * (resolution_m if distance_times_resolution else 1.0)
    return potential_scale * distance - gain_scale * stats[:, 0] * resolution_m


class ExploreLiteExplorer:
    name = NAME

    def __init__(self, config: ExploreConfig | None = None, rng_seed: int = 0) -> None:
        self.config = config or ExploreConfig()
        c = self.config.explore_lite
        self._cfg = c
        self._search = FrontierSearch(exclude_initial=c.centroid_excludes_initial)
        self._adapter = GoalAdapter(self.config.adapter)
        self._monitor = TerminationMonitor(self.config.termination, c.ends_on)
        self._blacklist: BoxBlacklist | None = None
        self._period_s = 1.0 / c.planner_frequency_hz
        self._next_plan_s: float | None = None
        self._plan_now = True
        self._prev_goal: tuple[float, float] | None = None    # last target (centroid), as prev_goal_
        self._prev_distance = math.inf
        self._last_progress_s = 0.0
        self._targets: dict[Goal, tuple[float, float]] = {}   # goal sent -> its frontier centroid
        self._done: Done | None = None
        self.last: Considered | None = None

    @property
    def blacklist(self) -> BoxBlacklist | None:
        return self._blacklist

    def step(self, snapshot: MapSnapshot, now_s: float, travelled_m: float) -> Goal | Done | None:
        if self._done is not None:
            return self._done
        fired = self._monitor.check(snapshot, now_s, travelled_m)
        if fired is not None:
            return self._finish(now_s, *fired)
        if self._blacklist is None:
            self._blacklist = BoxBlacklist(self._cfg.blacklist_tolerance_cells * snapshot.geometry.resolution_m)
        if cv2.countNonZero(cv2.compare(snapshot.tri, FREE, cv2.CMP_EQ)) == 0:
            self.last = Considered(now_s, "wait", extra={"why": "no map yet"})
            return None
        if not self._due(now_s):
            return None
        return self._make_plan(snapshot, now_s)

    def decide(self, snapshot: MapSnapshot, now_s: float) -> Goal | Done | None:
        """One ``makePlan`` now, forgetting the previous target (so a goal is produced, not "same goal")."""
        if self._done is not None:
            return self._done
        if self._blacklist is None:
            self._blacklist = BoxBlacklist(self._cfg.blacklist_tolerance_cells * snapshot.geometry.resolution_m)
        self._prev_goal = None
        return self._make_plan(snapshot, now_s)

    def report(self, goal: Goal, outcome: str) -> None:
        check_outcome(outcome)
        target = self._targets.pop(goal, None)
        if outcome == "failed" and target is not None and self._blacklist is not None:
            self._blacklist.add(*target)
        self._plan_now = True            # "find new goal immediately regardless of planning frequency"

    # --- internals ---------------------------------------------------------------------------------------

    def _due(self, now_s: float) -> bool:
        if self._next_plan_s is None:
            self._next_plan_s = now_s
        if self._plan_now or now_s >= self._next_plan_s:
            self._plan_now = False
            while self._next_plan_s <= now_s:
                self._next_plan_s += self._period_s
            return True
        return False

    def _make_plan(self, snapshot: MapSnapshot, now_s: float) -> Goal | Done | None:
        c = self._cfg
        res = snapshot.geometry.resolution_m
        stats, cells, starts = self._search.search(snapshot)
        kept = stats[:, 0] * res >= c.min_frontier_size_m
        cost = frontier_costs(stats, res, c.potential_scale, c.gain_scale, c.distance_times_resolution)
        rows = np.nonzero(kept)[0]
        rows = rows[np.argsort(cost[rows], kind="stable")]
        centroids = stats[rows][:, 1:3]
        view = {"stamp_s": now_s, "frontier_cells": _cells_of(cells, starts, rows, snapshot.geometry.width),
                "clusters_xy_m": centroids, "candidates_xy_m": centroids, "costs": cost[rows]}
        skipped = [""] * rows.shape[0]
        if rows.shape[0] == 0:
            return self._finish(now_s, "no_frontier", "no frontier of at least "
                                f"{c.min_frontier_size_m:.2f} m", view, skipped)
        while True:
            on_list = self._blacklist.mask(centroids)
            free = np.nonzero(~on_list)[0]
            for i in np.nonzero(on_list)[0]:
                skipped[i] = skipped[i] or "blacklisted"
            if free.shape[0] == 0:
                return self._finish(now_s, "all_blacklisted", f"{rows.shape[0]} frontiers, all blacklisted",
                                    view, skipped)
            k = int(free[0])
            target = (float(centroids[k, 0]), float(centroids[k, 1]))
            min_distance = float(stats[rows[k], 3])
            same_goal = self._prev_goal is not None and math.dist(self._prev_goal, target) < c.same_goal_tolerance_m
            self._prev_goal = target
            if not same_goal or self._prev_distance > min_distance:
                self._last_progress_s = now_s
                self._prev_distance = min_distance
            if now_s - self._last_progress_s > c.progress_timeout_s:
                self._blacklist.add(*target)
                skipped[k] = "no progress"
                continue                                   # "makePlan(); return;"
            if same_goal:
                self.last = Considered(status="keep", skipped=tuple(skipped), chosen=k, **view)
                return None
            goal_xy = self._adapter.snap(snapshot, *target)
            if goal_xy is None:                            # move_base would abort: blacklist and replan
                self._blacklist.add(*target)
                skipped[k] = "unreachable"
                continue
            goal = Goal(stamp_s=now_s, x_m=goal_xy[0], y_m=goal_xy[1], source=NAME,
                        info_gain=float(stats[rows[k], 0] * res))
            self._targets[goal] = target
            self.last = Considered(status="goal", skipped=tuple(skipped), chosen=k, **view)
            return goal

    def _finish(self, now_s: float, reason: str, detail: str, view: dict | None = None,
                skipped: list[str] | None = None) -> Done:
        self._done = Done(stamp_s=now_s, reason=reason, detail=detail)
        if view is None:
            view = {"stamp_s": now_s}
        self.last = Considered(status=f"done:{reason}", skipped=tuple(skipped or ()), **view)
        return self._done


def _cells_of(cells: np.ndarray, starts: np.ndarray, rows: np.ndarray, width: int) -> np.ndarray:
    """(iy, ix) of the cells of the kept frontiers."""
    if rows.shape[0] == 0:
        return np.zeros((0, 2), np.int32)
    flat = np.concatenate([cells[starts[r]:starts[r + 1]] for r in rows])
    return np.stack([flat // width, flat % width], axis=1).astype(np.int32)
