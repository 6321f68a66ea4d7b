"""Explicit termination shared by the explorers: ``coverage``, ``stuck`` and ``budget`` (the frontier-derived
``no_frontier`` / ``all_blacklisted`` are decided by each explorer from what it found).

- coverage: only with a boundary (known fraction of the boundary's cells) or a known free area (known free m^2 /
  ``known_area_m2``) reaching ``coverage_target``; without either there is nothing to measure coverage against.
- stuck: fewer than ``stuck_min_new_cells`` new known cells over ``stuck_distance_m`` of travel (30 m), or over
  ``stuck_time_s`` of time (an explorer that idles with no reachable goal never travels).
- budget: travelled distance or elapsed time past its limit.
"""
from __future__ import annotations

import cv2
import numpy as np

from ..mapping.snapshot import FREE, UNKNOWN, MapSnapshot
from .config import TerminationConfig


def known_cells(tri: np.ndarray) -> int:
    return int(tri.size - cv2.countNonZero(cv2.compare(tri, UNKNOWN, cv2.CMP_EQ)))


class TerminationMonitor:
    def __init__(self, config: TerminationConfig, ends_on: tuple[str, ...]) -> None:
        self.config = config
        self.ends_on = frozenset(ends_on)
        self._start_s: float | None = None
        self._anchor: tuple[float, float, int] | None = None   # (travelled_m, now_s, known) at the last news
        self.known = 0
        self.coverage: float | None = None

    def check(self, snapshot: MapSnapshot, now_s: float, travelled_m: float) -> tuple[str, str] | None:
        """(reason, detail) of the first rule that fires, or None."""
        cfg = self.config
        if self._start_s is None:
            self._start_s = now_s
        self.known = known_cells(snapshot.tri)
        self.coverage = self._coverage(snapshot)
        if "coverage" in self.ends_on and self.coverage is not None and self.coverage >= cfg.coverage_target:
            return "coverage", f"coverage {self.coverage:.3f} >= {cfg.coverage_target:.3f}"
        if "budget" in self.ends_on:
            if cfg.budget_distance_m > 0 and travelled_m >= cfg.budget_distance_m:
                return "budget", f"travelled {travelled_m:.1f} m >= {cfg.budget_distance_m:.1f} m"
            if cfg.budget_time_s > 0 and now_s - self._start_s >= cfg.budget_time_s:
                return "budget", f"ran {now_s - self._start_s:.1f} s >= {cfg.budget_time_s:.1f} s"
        return self._stuck(now_s, travelled_m) if "stuck" in self.ends_on else None

    def _stuck(self, now_s: float, travelled_m: float) -> tuple[str, str] | None:
        cfg = self.config
        if self._anchor is None or self.known >= self._anchor[2] + cfg.stuck_min_new_cells:
            self._anchor = (travelled_m, now_s, self.known)
            return None
        moved = travelled_m - self._anchor[0]
        waited = now_s - self._anchor[1]
        if moved >= cfg.stuck_distance_m:
            return "stuck", f"no new known cells over {moved:.1f} m of travel"
        if cfg.stuck_time_s > 0 and waited >= cfg.stuck_time_s:
            return "stuck", f"no new known cells for {waited:.1f} s"
        return None

    def _coverage(self, snapshot: MapSnapshot) -> float | None:
        if snapshot.boundary is not None:
            inside = snapshot.boundary
            n = int(np.count_nonzero(inside))
            if n == 0:
                return None
            return float(np.count_nonzero(inside & (snapshot.tri != UNKNOWN)) / n)
        if self.config.known_area_m2 > 0:
            free_m2 = cv2.countNonZero(cv2.compare(snapshot.tri, FREE, cv2.CMP_EQ)) * snapshot.geometry.resolution_m ** 2
            return float(min(free_m2 / self.config.known_area_m2, 1.0))
        return None
