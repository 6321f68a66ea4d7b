"""rrt_exploration (Umari & Mukhopadhyay 2017; hasauino/rrt_exploration ``single.launch``) behind the explorer
interface: its five nodes as one stage, stepped by the injected clock.

- Detectors (``rrt_kernels.grow``), each ``detector_rate_hz`` (100) iterations per second of ``now_s``: the global
  tree (steer ``global_eta_m`` 15 m) is rooted at the robot's first position and never reset; the local tree
  (``local_eta_m`` 1 m) restarts at the robot after each frontier point. Samples are uniform in the exploration
  window: the boundary's box if one is set, else the grid (the original's clicked rectangle). A segment that
  reaches unknown space yields a frontier point there; one through an obstacle is discarded; a free one grows
  the tree. Seeded ``numpy.random.Generator``.
- Filter: all points received so far are clustered by Mean-Shift (bandwidth 0.3 m, seeds = the points, as
  ``MeanShift(bandwidth=0.3)``; our compiled, identical implementation) and the centres replace them. A centre
  is published unless its costmap value (0..100, costmap_2d's translation of our cost layer) exceeds 70 or its
  information gain within half the info radius is below 0.2 m^2.
- Assigner: gain = unknown area within 1 m (``information_gain``), discounted around the assigned point
  (``discount``, with the original's cells-for-m^2 quirk); revenue = 3 * gain - Euclidean distance, gain x2
  within 3 m of the robot; while a goal is active, a centre within 3 m of the assigned point gets its undiscounted
  gain x2 instead. The best revenue is assigned; the next assignment waits ``delay_after_assignment_s`` (0.5 s).
  Re-assigning the current point is not a new goal.
- The original never terminates: this one ends on the shared ``stuck`` / ``budget`` only. It has no blacklist
  either (``blacklist_failed`` is an ablation). Candidates the goal adapter rejects are skipped, as move_base
  would fail on them.
"""
from __future__ import annotations

import math

import numpy as np

from ..mapping.snapshot import MapSnapshot
from ..messages import Done, Goal
from .base import Considered, check_outcome
from .blacklist import RadiusBlacklist
from .config import ExploreConfig, RrtConfig
from .goal_adapter import GoalAdapter
from .meanshift import mean_shift
from .rrt_kernels import discount, grow, information_gain
from .termination import TerminationMonitor

NAME = "rrt"


def occupancy_value(cost: np.ndarray) -> np.ndarray:
    """costmap_2d's OccupancyGrid translation of cost values: 0 -> 0, 1..252 -> 1 + 97 (c - 1) / 251 (1..98),
    253 -> 99, 254 -> 100, 255 (unknown) -> -1. A threshold of 70 drops costs of 183 and above."""
    c = np.asarray(cost).astype(np.int64)
    out = 1 + (97 * (c - 1)) // 251
    out = np.where(c == 0, 0, out)
    out = np.where(c == 253, 99, out)
    out = np.where(c == 254, 100, out)
    return np.where(c == 255, -1, out)


class _Tree:
    def __init__(self, x: float, y: float) -> None:
        self.xy = np.zeros((1024, 2))
        self.xy[0] = (x, y)
        self.count = 1

    def run(self, samples: np.ndarray, eta: float, snap: MapSnapshot, step: float, local: bool) -> np.ndarray:
        geo = snap.geometry
        found = np.zeros((max(samples.shape[0], 1), 2))
        total = 0
        done = 0
        rx, ry = snap.robot_xy_m
        while done < samples.shape[0]:
            if self.count >= self.xy.shape[0]:
                self.xy = np.concatenate([self.xy, np.zeros_like(self.xy)])
            self.count, nf, k = grow(self.xy, self.count, samples[done:], eta, snap.tri, geo.resolution_m,
                                     geo.origin_x_m, geo.origin_y_m, step, local, rx, ry, found[total:])
            total += nf
            done += k
        return found[:total]


class RrtExplorer:
    name = NAME

    def __init__(self, config: ExploreConfig | None = None, rng_seed: int = 0) -> None:
        self.config = config or ExploreConfig()
        self._cfg: RrtConfig = self.config.rrt
        self._rng = np.random.default_rng(rng_seed)
        self._adapter = GoalAdapter(self.config.adapter)
        self._monitor = TerminationMonitor(self.config.termination, self._cfg.ends_on)
        self.blacklist = RadiusBlacklist(self._cfg.blacklist_radius_m)
        self._global: _Tree | None = None
        self._local: _Tree | None = None
        self._last_s: float | None = None
        self._points = np.zeros((0, 2))          # the filter's accumulated frontier points / centres
        self.filtered = np.zeros((0, 2))         # what the filter publishes
        self._assigned: np.ndarray | None = None
        self._current: Goal | None = None
        self._next_assign_s = -math.inf
        self._done: Done | None = None
        self.last: Considered | None = None

    @property
    def tree_sizes(self) -> tuple[int, int]:
        return (self._global.count if self._global else 0, self._local.count if self._local else 0)

    def step(self, snapshot: MapSnapshot, now_s: float, travelled_m: float) -> Goal | Done | None:
        if self._done is not None:
            return self._done
        fired = self._monitor.check(snapshot, now_s, travelled_m)
        if fired is not None:
            self._done = Done(stamp_s=now_s, reason=fired[0], detail=fired[1])
            self.last = Considered(now_s, f"done:{fired[0]}", clusters_xy_m=self.filtered)
            return self._done
        detected = self._detect(snapshot, now_s)
        self._filter(snapshot, detected)
        if now_s < self._next_assign_s:
            return None
        return self._assign(snapshot, now_s)

    def report(self, goal: Goal, outcome: str) -> None:
        check_outcome(outcome)
        if outcome == "failed" and self._cfg.blacklist_failed:
            self.blacklist.add(goal.x_m, goal.y_m)
        if goal == self._current:
            self._current = None                 # move_base no longer ACTIVE: the robot is available

    # --- the five nodes -------------------------------------------------------------------------------------

    def _detect(self, snap: MapSnapshot, now_s: float) -> np.ndarray:
        c = self._cfg
        rx, ry = snap.robot_xy_m
        if self._global is None:
            self._global, self._local = _Tree(rx, ry), _Tree(rx, ry)
            self._assigned = np.array([rx, ry])  # the assigner starts by sending the robot its own position
            self._last_s = now_s
        n = int(min(round((now_s - self._last_s) * c.detector_rate_hz), c.max_iterations_per_step))
        self._last_s = now_s
        if n <= 0:
            return np.zeros((0, 2))
        x0, y0, x1, y1 = self._window(snap)
        step = snap.geometry.resolution_m * c.collision_step_fraction
        out = []
        for tree, eta, local in ((self._global, c.global_eta_m, False), (self._local, c.local_eta_m, True)):
            samples = np.empty((n, 2))
            samples[:, 0] = x0 + self._rng.random(n) * (x1 - x0)
            samples[:, 1] = y0 + self._rng.random(n) * (y1 - y0)
            out.append(tree.run(samples, eta, snap, step, local))
        return np.concatenate(out)

    def _window(self, snap: MapSnapshot) -> tuple[float, float, float, float]:
        geo = snap.geometry
        if snap.boundary is not None and snap.boundary.any():
            ys = np.nonzero(snap.boundary.any(axis=1))[0]
            xs = np.nonzero(snap.boundary.any(axis=0))[0]
            return (geo.origin_x_m + xs[0] * geo.resolution_m, geo.origin_y_m + ys[0] * geo.resolution_m,
                    geo.origin_x_m + (xs[-1] + 1) * geo.resolution_m, geo.origin_y_m + (ys[-1] + 1) * geo.resolution_m)
        return (geo.origin_x_m, geo.origin_y_m, geo.origin_x_m + geo.width * geo.resolution_m,
                geo.origin_y_m + geo.height * geo.resolution_m)

    def _filter(self, snap: MapSnapshot, detected: np.ndarray) -> None:
        c = self._cfg
        if detected.shape[0]:
            self._points = np.concatenate([self._points, detected])
        if self._points.shape[0] > 1:
            self._points, _ = mean_shift(self._points, c.meanshift_bandwidth_m)
        centres = self._points
        if centres.shape[0] == 0:
            self.filtered = centres
            return
        geo = snap.geometry
        iy, ix = geo.cells_of(centres)
        inside = (iy >= 0) & (iy < geo.height) & (ix >= 0) & (ix < geo.width)
        value = np.full(centres.shape[0], 100)
        value[inside] = occupancy_value(snap.cost[iy[inside], ix[inside]])
        gain = np.array([information_gain(snap.tri, geo.resolution_m, geo.origin_x_m, geo.origin_y_m, x, y,
                                          c.info_radius_m * 0.5) for x, y in centres])
        keep = ~(value > c.costmap_clearing_threshold) & ~(gain < c.filter_min_gain_m2)
        self.filtered = centres[keep]

    def _assign(self, snap: MapSnapshot, now_s: float) -> Goal | None:
        c = self._cfg
        cents = self.filtered
        if cents.shape[0] == 0:
            self.last = Considered(now_s, "wait", extra={"why": "no frontier points yet", **self._counts()})
            return None
        geo = snap.geometry
        args = (snap.tri, geo.resolution_m, geo.origin_x_m, geo.origin_y_m)
        gain = np.array([information_gain(*args, x, y, c.info_radius_m) for x, y in cents])
        per_cell = 1.0 if c.discount_in_cells else geo.resolution_m ** 2
        gain = discount(*args, self._assigned[0], self._assigned[1], np.ascontiguousarray(cents), gain,
                        c.info_radius_m, per_cell)
        robot = np.array(snap.robot_xy_m)
        dist = np.hypot(*(cents - robot).T)
        gain = np.where(dist <= c.hysteresis_radius_m, gain * c.hysteresis_gain, gain)
        if self._current is not None:          # busy: re-assignment with the bonus around the assigned point
            near = np.hypot(*(cents - self._assigned).T) < c.hysteresis_radius_m
            fresh = np.array([information_gain(*args, x, y, c.info_radius_m) for x, y in cents[near]])
            gain[near] = fresh * c.hysteresis_gain
        revenue = c.info_multiplier * gain - dist
        skipped = ["blacklisted" if b else "" for b in self.blacklist.mask(cents)]
        view = {"stamp_s": now_s, "clusters_xy_m": cents, "candidates_xy_m": cents, "costs": -revenue,
                "extra": self._counts()}
        for k in np.argsort(-revenue, kind="stable"):
            if skipped[k]:
                continue
            xy = self._adapter.snap(snap, *cents[k])
            if xy is None:
                skipped[k] = "rejected"
                continue
            self._next_assign_s = now_s + c.delay_after_assignment_s
            self._assigned = cents[k].copy()
            if self._current is not None and (self._current.x_m, self._current.y_m) == xy:
                self.last = Considered(status="keep", skipped=tuple(skipped), chosen=int(k), **view)
                return None
            self._current = Goal(stamp_s=now_s, x_m=xy[0], y_m=xy[1], source=NAME, info_gain=float(gain[k]))
            self.last = Considered(status="goal", skipped=tuple(skipped), chosen=int(k), **view)
            return self._current
        self.last = Considered(status="wait", skipped=tuple(skipped), **view)
        return None

    def _counts(self) -> dict:
        g, loc = self.tree_sizes
        return {"global_vertices": g, "local_vertices": loc, "points": int(self._points.shape[0])}
