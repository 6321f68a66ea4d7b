"""The latest revolutions' planar returns, kept as points in ``odom`` for the controller's footprint test.

Why: the 5 cm grid puts a wall at a cell edge up to a cell away from where the returns say it is, and a 0.58 m wide
robot has only 4 cm a side in a 0.66 m door. The grid stays the map (planning, exploration, memory); near the
robot the footprint test uses these points instead of the whole cells they explain (control/footprint.py), as
Nav2's collision monitor works on raw points.

What is kept: for each of the last ``memory_revolutions`` scans, every hit as its measured point (``xy_m``) and as
the point the grid marked (``mark_xy_m``: ``hit_offset_m`` farther along the beam, whose cell the grid set
occupied), with the scan's sequence number (``rev``). A window uses, per cell, only the newest revolution that
put points in it, so the noise of many revolutions does not pile up into a thicker wall; older revolutions stand
in where the newest sees nothing (a jamb inside the self filter or the 0.3 m minimum range as the robot passes).

Noise: with ``median_beams`` = 3 a hit's range is the median of its own and its two azimuth neighbours' when all
three are hits within ``median_window_m`` of each other (one surface): exact on a straight wall, about two thirds
of the per-beam noise, and a convex corner's tip moves back by at most one bin's worth of range.
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from ..config import positive


@dataclass(frozen=True)
class HitMemoryConfig:
    """TOML ``[mapping.hits]``."""
    memory_revolutions: int = 20        # 2 s at 10 Hz: covers a jamb while the robot's body passes it
    keep_radius_m: float = 3.0          # returns farther than this from where they were seen are not kept
    median_beams: int = 3               # 1 = raw ranges; 3 = median of each hit and its azimuth neighbours
    median_window_m: float = 0.05       # ... only when the three ranges lie within this of each other

    def __post_init__(self) -> None:
        if self.memory_revolutions < 0:
            raise ValueError("memory_revolutions must be >= 0 (0 = no points: the footprint test uses the grid)")
        positive("keep_radius_m", self.keep_radius_m)
        if self.median_beams not in (1, 3):
            raise ValueError("median_beams must be 1 or 3")
        if self.median_window_m < 0:
            raise ValueError("median_window_m must be >= 0")


@dataclass(frozen=True)
class HitPoints:
    """Points of the kept revolutions, oldest first: (N, 2) float64 measured and marked positions in ``odom``,
    (N,) int64 revolution sequence numbers."""
    xy_m: np.ndarray
    mark_xy_m: np.ndarray
    rev: np.ndarray

    @classmethod
    def empty(cls) -> "HitPoints":
        return cls(np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0, np.int64))

    def __len__(self) -> int:
        return int(self.rev.shape[0])


def median_ranges(ranges_m: np.ndarray, hit: np.ndarray, window_m: float) -> np.ndarray:
    """Median of three along the scan (circular) where a hit and both neighbours are hits within ``window_m``."""
    r = np.asarray(ranges_m, dtype=np.float64)
    if r.shape[0] < 3:
        return r.copy()
    prev, nxt = np.roll(r, 1), np.roll(r, -1)
    lo, hi = np.minimum(prev, nxt), np.maximum(prev, nxt)
    median = np.maximum(lo, np.minimum(hi, r))             # the median of three, without sorting
    spread = np.maximum(hi, r) - np.minimum(lo, r)
    ok = hit & np.roll(hit, 1) & np.roll(hit, -1) & (spread <= window_m)
    return np.where(ok, median, r)


class HitMemory:
    """The ring of the last revolutions' points. ``add`` takes one scan's hits (beam origins, headings, ranges,
    in odom); ``points(x, y)`` is what a snapshot carries."""

    def __init__(self, config: HitMemoryConfig = HitMemoryConfig(), hit_offset_m: float = 0.0) -> None:
        self.config = config
        self.hit_offset_m = float(hit_offset_m)
        self._revs: deque[tuple[np.ndarray, np.ndarray, int]] = deque(maxlen=max(config.memory_revolutions, 1))
        self._seq = 0
        # The kept revolutions stacked once per add (oldest first), so a snapshot's lookup is one distance test.
        self._xy, self._mark, self._rev = np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0, np.int64)

    def add(self, ox: np.ndarray, oy: np.ndarray, heading: np.ndarray, ranges_m: np.ndarray,
            hit: np.ndarray) -> None:
        """One scan, its beams in scan (azimuth) order: origins, headings (odom), measured ranges, hit flags."""
        if self.config.memory_revolutions == 0:
            return
        r = median_ranges(ranges_m, hit, self.config.median_window_m) if self.config.median_beams == 3 else ranges_m
        # only returns within keep_radius_m of where they were seen from: a far one is no footprint matter
        h = np.asarray(hit, dtype=bool) & (np.asarray(r, dtype=np.float64) <= self.config.keep_radius_m)
        c, s = np.cos(heading[h]), np.sin(heading[h])
        rr = np.asarray(r, dtype=np.float64)[h]
        xy = np.column_stack((ox[h] + rr * c, oy[h] + rr * s))
        mark = np.column_stack((ox[h] + (rr + self.hit_offset_m) * c, oy[h] + (rr + self.hit_offset_m) * s))
        if len(self._revs) == self._revs.maxlen:
            drop = len(self._revs[0][0])                      # the oldest revolution leaves the stack
            self._xy, self._mark, self._rev = self._xy[drop:], self._mark[drop:], self._rev[drop:]
        self._revs.append((xy, mark, self._seq))
        self._xy = np.concatenate((self._xy, xy))
        self._mark = np.concatenate((self._mark, mark))
        self._rev = np.concatenate((self._rev, np.full(len(xy), self._seq, np.int64)))
        self._seq += 1

    def points(self, x_m: float, y_m: float) -> HitPoints:
        """The kept points (each within ``keep_radius_m`` of where it was seen from; the controller's window
        crops them). No copy: the stacks are replaced, never written, so a snapshot's arrays stay as they were."""
        if not self._revs:
            return HitPoints.empty()
        return HitPoints(self._xy, self._mark, self._rev)
