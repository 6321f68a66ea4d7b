"""The stretch of the global path the controller tracks this cycle.

The path is resampled every ``spacing_m`` so critics compare trajectories against points, not segments. The robot's
place on it is the nearest resampled point (the whole path is searched: the controller keeps no progress state, so
a replanned or restarted path needs no reset); the local path runs from there ``lookahead_m`` ahead and its end is
the carrot the goal-distance critic pulls towards.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


def resample(xy: np.ndarray, spacing_m: float) -> np.ndarray:
    """Points every ``spacing_m`` along the polyline (its vertices' first and last points included)."""
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    if len(xy) < 2:
        return xy.copy()
    seg = np.hypot(*np.diff(xy, axis=0).T)
    s = np.concatenate(([0.0], np.cumsum(seg)))
    if s[-1] <= 0.0:
        return xy[:1].copy()
    n = int(math.ceil(s[-1] / spacing_m))
    t = np.linspace(0.0, s[-1], n + 1)
    return np.column_stack((np.interp(t, s, xy[:, 0]), np.interp(t, s, xy[:, 1])))


def nearest_on_polyline(xy: np.ndarray, x: float, y: float) -> tuple[int, float, float]:
    """(segment index, distance, t in [0, 1] along that segment) of the polyline's point nearest (x, y); the
    polyline has at least two points."""
    a, b = xy[:-1], xy[1:]
    ab = b - a
    l2 = np.maximum((ab ** 2).sum(axis=1), 1e-12)
    t = np.clip(((x - a[:, 0]) * ab[:, 0] + (y - a[:, 1]) * ab[:, 1]) / l2, 0.0, 1.0)
    d = np.hypot(a[:, 0] + t * ab[:, 0] - x, a[:, 1] + t * ab[:, 1] - y)
    k = int(np.argmin(d))
    return k, float(d[k]), float(t[k])


@dataclass(frozen=True)
class LocalPath:
    points: np.ndarray       # (M, 2) from the robot's nearest path point, lookahead_m ahead (M >= 1)
    headings: np.ndarray     # (M,) path direction at each point (rad)
    carrot: np.ndarray       # (2,) the last local point
    goal: np.ndarray         # (2,) the path's end
    remaining_m: float       # path length from the robot's nearest point to the end
    offset_m: float          # the robot's distance from that point
    spacing_m: float         # between consecutive points

    @classmethod
    def of(cls, path_xy: np.ndarray, x_m: float, y_m: float, lookahead_m: float, spacing_m: float) -> "LocalPath":
        return cls.from_dense(resample(path_xy, spacing_m), x_m, y_m, lookahead_m, spacing_m)

    @classmethod
    def from_dense(cls, dense: np.ndarray, x_m: float, y_m: float, lookahead_m: float,
                   spacing_m: float) -> "LocalPath":
        """From a path already resampled at ``spacing_m`` (the controller keeps it while the path is the same)."""
        d = np.hypot(dense[:, 0] - x_m, dense[:, 1] - y_m)
        i0 = int(np.argmin(d))
        n_ahead = int(math.ceil(lookahead_m / spacing_m))
        pts = dense[i0:i0 + n_ahead + 1]
        if len(dense) >= 2:
            diffs = np.diff(dense, axis=0)
            heading_all = np.arctan2(diffs[:, 1], diffs[:, 0])
            heading_all = np.concatenate((heading_all, heading_all[-1:]))
        else:
            heading_all = np.array([math.atan2(dense[0, 1] - y_m, dense[0, 0] - x_m)])
        seg = np.hypot(*np.diff(dense[i0:], axis=0).T).sum() if len(dense) - i0 >= 2 else 0.0
        return cls(points=pts, headings=heading_all[i0:i0 + n_ahead + 1], carrot=pts[-1].copy(),
                   goal=dense[-1].copy(), remaining_m=float(seg), offset_m=float(d[i0]),
                   spacing_m=float(spacing_m))


class DensePath:
    """A resampled path with what every cycle's ``LocalPath`` would recompute from it kept once: the heading of
    each point and the length of each segment (the remaining length is the numpy sum of the same values, so it is
    the very number ``LocalPath.from_dense`` gives). The controller keeps one while the planner's path is the same."""

    def __init__(self, dense: np.ndarray) -> None:
        self.points = dense
        self._headings: np.ndarray | None = None
        self._segments: np.ndarray | None = None
        if len(dense) >= 2:
            diffs = np.diff(dense, axis=0)
            heading_all = np.arctan2(diffs[:, 1], diffs[:, 0])
            self._headings = np.concatenate((heading_all, heading_all[-1:]))
            self._segments = np.hypot(*diffs.T)
        self._goal = dense[-1].copy() if len(dense) else None

    def local(self, x_m: float, y_m: float, lookahead_m: float, spacing_m: float) -> LocalPath:
        """``LocalPath.from_dense(self.points, ...)``, value for value."""
        dense = self.points
        if self._headings is None:
            return LocalPath.from_dense(dense, x_m, y_m, lookahead_m, spacing_m)
        d = np.hypot(dense[:, 0] - x_m, dense[:, 1] - y_m)
        i0 = int(np.argmin(d))
        n_ahead = int(math.ceil(lookahead_m / spacing_m))
        pts = dense[i0:i0 + n_ahead + 1]
        seg = self._segments[i0:].sum() if len(dense) - i0 >= 2 else 0.0
        return LocalPath(points=pts, headings=self._headings[i0:i0 + n_ahead + 1], carrot=pts[-1].copy(),
                         goal=self._goal.copy(), remaining_m=float(seg), offset_m=float(d[i0]),
                         spacing_m=float(spacing_m))
