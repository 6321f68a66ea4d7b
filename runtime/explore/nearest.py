"""Yamauchi's frontier-based exploration (1997): go to the nearest accessible, unvisited frontier.

- Frontier cells: cells the robot's centre may occupy with an unknown 8-neighbour, raw (no denoising); frontier
  regions: their 8-connected groups of at least the robot's size (``min_region_m``, the Scout-Mini's 0.58 m
  width). With none accessible or usable (all blacklisted or visited), the same on every free cell
  (``narrow_fallback``, as ours; frontier_cells.py).
- Nearest accessible by path: a region's distance is the smallest path distance (``reach_m``, from the map stage,
  not a straight line) to any of its cells, or, for cells inside the inflation, to the nearest reachable cell
  that sees them within the goal adapter's radius; the nearest region wins, regions with no such cell are
  inaccessible.
- Goal: the region's centroid through the shared goal adapter; if the adapter rejects it (a curved frontier's
  centroid can lie far from any reachable cell), or it lies farther than the adapter's snap radius from every
  cell of the region (the ring of frontier round a robot in a hall wider than the sensor's range has its
  centroid at the robot: the goal was reached at once, marked visited, and the run ended ``all_blacklisted`` at
  9 % coverage on a HouseExpo map), the reachable cell nearest the region's cell nearest its centroid, or failing
  that the region's nearest reachable cell.
- Replanning happens on arrival or failure only (``replan_period_s`` = 0), as in the original, where the robot
  senses and detects frontiers again after reaching each one. A reached goal marks its surroundings visited
  ("unvisited frontier"), a failed one inaccessible; both exclude regions whose goal falls within their radius.
- Ends on ``no_frontier`` / ``all_blacklisted``, and on the shared ``stuck`` / ``budget``.
"""
from __future__ import annotations

import math

import numpy as np

from ..mapping.snapshot import MapSnapshot
from ..messages import Done, Goal
from .base import Considered, check_outcome
from .blacklist import RadiusBlacklist
from .config import ExploreConfig
from .frontier_cells import NO_AVOID, anything_reachable, avoid_cells, frontier_groups, snap_to_reach
from .goal_adapter import GoalAdapter
from .termination import TerminationMonitor

NAME = "nearest"


def region_table(snapshot: MapSnapshot, cells: np.ndarray, labels: np.ndarray, n_regions: int, snap_cells: int,
                 avoid: tuple[np.ndarray, float] = (NO_AVOID, 0.0)
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per region: path distance, centroid (m), the index of its cell nearest the centroid and of its cell
    with the shortest path; per cell: the reachable cell it snaps to (-1 where none; none within ``avoid``,
    ``snap_to_reach``'s points and squared radius in cells: the visited goals)."""
    geo = snapshot.geometry
    if n_regions == 0:
        none = np.zeros(0, np.int64)
        return np.zeros(0), np.zeros((0, 2)), none, none, np.zeros((0, 2), np.int32)
    xy = np.empty((cells.shape[0], 2))
    xy[:, 0] = geo.origin_x_m + (cells[:, 1] + 0.5) * geo.resolution_m
    xy[:, 1] = geo.origin_y_m + (cells[:, 0] + 0.5) * geo.resolution_m
    snapped, path = snap_to_reach(cells, snapshot.reach_m, snapshot.tri, snapshot.cost, snap_cells, *avoid)
    dist = np.full(n_regions, np.inf)
    np.minimum.at(dist, labels, path)
    count = np.bincount(labels, minlength=n_regions)
    centroid = np.stack([np.bincount(labels, xy[:, 0], n_regions), np.bincount(labels, xy[:, 1], n_regions)], 1)
    centroid /= count[:, None]
    d2 = ((xy - centroid[labels]) ** 2).sum(axis=1)
    regions = np.arange(n_regions)
    by_centroid = np.lexsort((d2, labels))
    nearest_centroid = by_centroid[np.searchsorted(labels[by_centroid], regions)]
    by_path = np.lexsort((path, labels))
    shortest = by_path[np.searchsorted(labels[by_path], regions)]
    return dist, centroid, nearest_centroid, shortest, snapped


class NearestExplorer:
    name = NAME

    def __init__(self, config: ExploreConfig | None = None, rng_seed: int = 0) -> None:
        self.config = config or ExploreConfig()
        self._cfg = self.config.nearest
        self.blacklist = RadiusBlacklist(self._cfg.blacklist_radius_m)
        self.visited = RadiusBlacklist(self._cfg.visited_radius_m)
        self._adapter = GoalAdapter(self.config.adapter)
        self._monitor = TerminationMonitor(self.config.termination, self._cfg.ends_on)
        self._current: Goal | None = None
        self._last_plan_s: float | None = None
        self._done: Done | None = None
        self.last: Considered | None = None

    def step(self, snapshot: MapSnapshot, now_s: float, travelled_m: float) -> Goal | Done | None:
        if self._done is not None:
            return self._done
        fired = self._monitor.check(snapshot, now_s, travelled_m)
        if fired is not None:
            return self._finish(now_s, *fired)
        period = self._cfg.replan_period_s
        if self._current is not None and not (period > 0 and now_s - self._last_plan_s >= period):
            return None
        return self._plan(snapshot, now_s)

    def report(self, goal: Goal, outcome: str) -> None:
        check_outcome(outcome)
        if outcome == "failed":
            self.blacklist.add(goal.x_m, goal.y_m)
        elif outcome == "reached":
            self.visited.add(goal.x_m, goal.y_m)
        if goal == self._current:
            self._current = None

    def _plan(self, snapshot: MapSnapshot, now_s: float) -> Goal | Done | None:
        """The nearest usable region on the inflated grid; where none is accessible or every accessible one is
        blacklisted or visited, the same on every free cell (``narrow_fallback``): a corridor under ~0.9 m ends
        in a passable frontier shorter than ``min_region_m``, which only the free-cell base sees."""
        self._last_plan_s = now_s
        res = snapshot.geometry.resolution_m
        min_cells = max(1, int(math.ceil(self._cfg.min_region_m / res - 1e-9)))
        snap_cells = int(math.floor(self.config.adapter.snap_radius_m / res + 1e-9))
        excluded = None                    # the first base with accessible regions, all excluded
        avoid = avoid_cells(snapshot.geometry, self.visited.points_xy_m, self._cfg.visited_radius_m)
        for base in ("passable", "free") if self._cfg.narrow_fallback else ("passable",):
            cells, labels, sizes = frontier_groups(snapshot, 0, min_cells, base, self._cfg.wall_gap_cells)
            table = region_table(snapshot, cells, labels, sizes.shape[0], snap_cells, avoid)
            if not np.isfinite(table[0]).any():
                continue
            chosen, goals, skipped = self._nearest_usable(snapshot, cells, table)
            view = {"stamp_s": now_s, "frontier_cells": cells, "clusters_xy_m": table[1], "candidates_xy_m": goals,
                    "costs": table[0]}
            if chosen >= 0:
                goal = Goal(stamp_s=now_s, x_m=float(goals[chosen, 0]), y_m=float(goals[chosen, 1]), source=NAME,
                            info_gain=float(sizes[chosen] * res))
                self._current = goal
                self.last = Considered(status="goal", skipped=tuple(skipped), chosen=chosen, **view)
                return goal
            excluded = excluded or (view, skipped, sizes.shape[0])
        if excluded is not None:
            view, skipped, n = excluded
            return self._finish(now_s, "all_blacklisted", f"{n} regions, all excluded", view, skipped)
        if not anything_reachable(snapshot):
            self.last = Considered(now_s, "wait", extra={"why": "nothing reachable"})
            return None
        return self._finish(now_s, "no_frontier", "no accessible frontier region", {"stamp_s": now_s})

    def _nearest_usable(self, snapshot: MapSnapshot, cells: np.ndarray, table: tuple
                        ) -> tuple[int, np.ndarray, list[str]]:
        """(region index or -1, goal per region tried (NaN where not), skip reason per region)."""
        dist, centroid, near_cell, shortest, snapped = table
        goals = np.full((dist.shape[0], 2), np.nan)
        skipped = ["" if np.isfinite(d) else "inaccessible" for d in dist]
        for r in np.argsort(dist, kind="stable"):
            if skipped[r]:
                continue
            near_xy = snapshot.geometry.xy_of(int(cells[near_cell[r], 0]), int(cells[near_cell[r], 1]))
            on_region = math.dist(near_xy, centroid[r]) <= self.config.adapter.snap_radius_m
            xy = self._adapter.snap(snapshot, *centroid[r]) if on_region else None
            if xy is None:
                c = snapped[near_cell[r]] if snapped[near_cell[r], 0] >= 0 else snapped[shortest[r]]
                xy = snapshot.geometry.xy_of(int(c[0]), int(c[1]))
            goals[r] = xy
            if self.blacklist.contains(*xy):
                skipped[r] = "blacklisted"
            elif self.visited.contains(*xy):
                skipped[r] = "visited"
            else:
                return int(r), goals, skipped
        return -1, goals, skipped

    def _finish(self, now_s: float, reason: str, detail: str, view: dict | None = None,
                skipped: list[str] | None = None) -> Done:
        self._done = Done(stamp_s=now_s, reason=reason, detail=detail)
        self.last = Considered(status=f"done:{reason}", skipped=tuple(skipped or ()), **(view or {"stamp_s": now_s}))
        return self._done
