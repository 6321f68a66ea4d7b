"""Ours: the frontier-rescue explorer (``frontier``), the paper's rescue pipeline (``rescue.py``) with the memory a
real robot needs around it.

- Frontiers on the inflated grid first (denoised, the paper's pipeline); when none of them is reachable or usable
  (every reachable one blacklisted, visited or rejected), the same without the denoising opening (a frontier one
  cell wide along a rotated wall or at the end of a fan of beams is what the opening removes first: on two dev
  maps that ended exploration at 33 % and 44 % with ``no_frontier``; the end of a corridor's narrow passable
  channel, ``_stages``), and then the fallback on every free cell (``narrow_fallback``; pockets behind openings
  narrower than the robot, looked at from a reachable cell).
- Blacklist: a goal reported ``failed`` (the planner/controller could not get there) excludes every candidate
  within ``blacklist_radius_m``. A ``preempted`` goal is never a failure. A ``reached`` goal marks its
  surroundings visited (``visited_radius_m``): a frontier still there is a pocket the sensor cannot see from
  where the robot stood (e.g. inside the 0.3 m minimum range), and choosing it again would loop without moving.
  Its next view point, if any, lies outside every visited circle (``rescue(visited_xy_m=...)``): a pocket behind a
  narrow opening, partly seen from one place, is looked at from another (dm_train_484_c14's slot: three places
  along the wall, each seeing deeper; it had ended ``all_blacklisted`` at the first).
- Hysteresis: between reports the goal is re-checked every ``replan_period_s``; it is kept while frontier cells
  remain within ``goal_valid_m`` of the cluster centre it was chosen for (its frontier is not explored yet) and
  no candidate is cheaper by more than ``hysteresis_m``. A report (reached / failed / preempted) replans at once.
- Termination: ``no_frontier`` (no frontier a reachable cell sees within ``view_radius_m``), ``all_blacklisted``
  (reachable candidates exist but every one is excluded or rejected by the goal adapter), and the shared
  ``coverage`` / ``stuck`` / ``budget``.
  A step with nothing reachable at all (the robot inside the inflation, or no map yet) waits instead of ending.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from ..mapping.snapshot import MapSnapshot
from ..messages import Done, Goal
from .base import Considered, check_outcome
from .blacklist import RadiusBlacklist
from .config import ExploreConfig
from .goal_adapter import GoalAdapter
from .rescue import RescueResult, rescue
from .termination import TerminationMonitor

NAME = "frontier"


class FrontierExplorer:
    name = NAME

    def __init__(self, config: ExploreConfig | None = None, rng_seed: int = 0) -> None:
        self.config = config or ExploreConfig()
        self._cfg = self.config.frontier
        self._raw = dataclasses.replace(self._cfg, denoise_cells=0)     # the retry without the opening
        self.blacklist = RadiusBlacklist(self._cfg.blacklist_radius_m)
        self.visited = RadiusBlacklist(self._cfg.visited_radius_m)
        self._adapter = GoalAdapter(self.config.adapter)
        self._monitor = TerminationMonitor(self.config.termination, self._cfg.ends_on)
        self._current: Goal | None = None
        self._target = np.zeros(2)               # the cluster centre the current goal looks at
        self._last_plan_s: float | None = None
        self._plan_now = True
        self._done: Done | None = None
        self.last: Considered | None = None
        self.last_result: RescueResult | None = None
        self.rescues = 0                         # goals the rescue pipeline chose (summary.json's ``rescues``)

    @property
    def current_goal(self) -> Goal | None:
        return self._current

    def step(self, snapshot: MapSnapshot, now_s: float, travelled_m: float) -> Goal | Done | None:
        if self._done is not None:
            return self._done
        fired = self._monitor.check(snapshot, now_s, travelled_m)
        if fired is not None:
            return self._finish(now_s, *fired)
        due = (self._plan_now or self._current is None or self._last_plan_s is None
               or now_s - self._last_plan_s >= self._cfg.replan_period_s)
        if not due:
            return None
        return self._plan(snapshot, now_s, keep_allowed=not self._plan_now)

    def decide(self, snapshot: MapSnapshot, now_s: float) -> Goal | Done | None:
        """A full rescue decision now, without hysteresis (what a report triggers; the hybrid's rescue call)."""
        if self._done is not None:
            return self._done
        return self._plan(snapshot, now_s, keep_allowed=False)

    def report(self, goal: Goal, outcome: str) -> None:
        check_outcome(outcome)
        if outcome == "failed":
            self.blacklist.add(goal.x_m, goal.y_m)
        elif outcome == "reached":
            self.visited.add(goal.x_m, goal.y_m)
        if self._current is not None and goal == self._current:
            self._current = None
            self._plan_now = True

    # --- internals ---------------------------------------------------------------------------------------

    def _plan(self, snapshot: MapSnapshot, now_s: float, keep_allowed: bool) -> Goal | Done | None:
        self._plan_now = False
        self._last_plan_s = now_s
        first = None                 # the first stage with reachable candidates: what all_blacklisted reports
        for result in self._stages(snapshot):
            self.last_result = result
            view = {"stamp_s": now_s, "frontier_cells": result.cells, "clusters_xy_m": result.centres_xy_m,
                    "candidates_xy_m": result.goals_xy_m, "costs": result.cost, "extra": {"base": result.base}}
            if not result.reachable.any():
                if not result.any_reachable:
                    view["extra"]["why"] = "nothing reachable"
                    self.last = Considered(status="wait", **view)
                    return None
                continue
            goals = result.goals_xy_m
            skipped = np.full(goals.shape[0], "", dtype=object)
            skipped[~result.reachable] = "unreachable"
            skipped[(skipped == "") & self.blacklist.mask(goals)] = "blacklisted"
            skipped[(skipped == "") & self.visited.mask(goals)] = "visited"
            best, best_xy = self._first_usable(snapshot, result, skipped)
            if best >= 0:
                return self._choose(snapshot, result, view, skipped, best, best_xy, now_s, keep_allowed)
            first = first or (result, view, skipped)
        if first is None:
            return self._finish(now_s, "no_frontier",
                                f"no reachable frontier ({self.last_result.cells.shape[0]} cells seen)", view)
        result, view, skipped = first
        self.last_result = result
        return self._finish(now_s, "all_blacklisted", f"{result.goals_xy_m.shape[0]} candidates, none usable",
                            view, skipped)

    def _stages(self, snapshot: MapSnapshot):
        """The rescue on the inflated grid; then without the denoising opening; then on every free cell. A stage
        runs only where the ones before it offered nothing usable (no reachable candidate, or every reachable one
        blacklisted, visited or rejected): a corridor narrower than about 0.9 m leaves a passable channel whose
        end is a frontier of under ``min_group_m`` once the opening has thinned it (he_e3fb5a6f: 4 cells; 13
        raw), so the first stage alone ended exploration ``all_blacklisted`` at 58 % with that corridor open."""
        visited = self.visited.points_xy_m              # no view point where one was reached (rescue.py)
        yield rescue(snapshot, self._cfg, visited_xy_m=visited)
        if self._cfg.denoise_cells > 1:
            yield rescue(snapshot, self._raw, visited_xy_m=visited)         # thin frontiers the opening removed
        if self._cfg.narrow_fallback:       # pockets behind openings narrower than the robot
            yield rescue(snapshot, self._cfg, base="free", visited_xy_m=visited)

    def _choose(self, snapshot: MapSnapshot, result: RescueResult, view: dict, skipped: np.ndarray, best: int,
                best_xy: tuple[float, float], now_s: float, keep_allowed: bool) -> Goal | None:
        if keep_allowed and self._current is not None and self._keep(snapshot, result, skipped, best):
            self.last = Considered(status="keep", skipped=tuple(skipped), chosen=best, **view)
            return None
        goal = Goal(stamp_s=now_s, x_m=best_xy[0], y_m=best_xy[1], source=NAME,
                    info_gain=float(result.size_m[best]))
        self._current = goal
        self._target = result.centres_xy_m[best].copy()
        self.last = Considered(status="goal", skipped=tuple(skipped), chosen=best, **view)
        self.rescues += 1
        return goal

    def _first_usable(self, snapshot: MapSnapshot, result: RescueResult, skipped: np.ndarray
                      ) -> tuple[int, tuple[float, float] | None]:
        for k in result.order:
            if skipped[k]:
                continue
            xy = self._adapter.snap(snapshot, *result.goals_xy_m[k])
            if xy is None:
                skipped[k] = "rejected"
                continue
            return int(k), xy
        return -1, None

    def _keep(self, snapshot: MapSnapshot, result: RescueResult, skipped: np.ndarray, best: int) -> bool:
        """Hysteresis: keep the current goal while the frontier it was chosen for is still there (frontier cells
        within ``goal_valid_m`` of that cluster's centre), the goal is still safe, and no candidate is cheaper by
        more than ``hysteresis_m``. (Mean-Shift centres along a frontier shift between map updates, so the test
        is on the frontier cells, not on the candidates.)"""
        cur, target = self._current, self._target
        if not self._adapter.is_safe(snapshot, cur.x_m, cur.y_m):
            return False
        geo = snapshot.geometry
        cells_xy = np.empty((result.cells.shape[0], 2))
        cells_xy[:, 0] = geo.origin_x_m + (result.cells[:, 1] + 0.5) * geo.resolution_m
        cells_xy[:, 1] = geo.origin_y_m + (result.cells[:, 0] + 0.5) * geo.resolution_m
        near = np.hypot(cells_xy[:, 0] - target[0], cells_xy[:, 1] - target[1]) <= self._cfg.goal_valid_m
        if not near.any():
            return False                     # its frontier has been explored
        d = np.hypot(result.centres_xy_m[:, 0] - target[0], result.centres_xy_m[:, 1] - target[1])
        k = int(np.argmin(d))
        size_m = result.size_m[k] if d[k] <= self._cfg.bandwidth_m else near.sum() * geo.resolution_m
        iy, ix = geo.cell_of(cur.x_m, cur.y_m)
        current_cost = float(snapshot.reach_m[iy, ix]) - self._cfg.gain_weight * size_m
        return not result.cost[best] < current_cost - self._cfg.hysteresis_m

    def _finish(self, now_s: float, reason: str, detail: str, view: dict | None = None,
                skipped: np.ndarray | None = None) -> Done:
        self._done = Done(stamp_s=now_s, reason=reason, detail=detail)
        view = view or {"stamp_s": now_s}
        self.last = Considered(status=f"done:{reason}", skipped=tuple(skipped) if skipped is not None else (),
                               **view)
        return self._done
