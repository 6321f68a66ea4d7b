"""Path alignment: stay on the planned path and face along it.

Two terms, both against the local path (the stretch ahead of the robot): the mean distance from the rollout's
sample points (``samples`` of them, evenly spaced in time) to the path polyline, over ``distance_norm_m``; and
the angle between the rollout's final heading and the direction from its end to a pursuit point, the path point
``heading_lookahead_m`` beyond the one nearest that end, over pi, weighted by ``heading_weight``. The heading term
is what turns a robot that faces away from its path, where every position-based cost is blind to rotation in place.
A pursuit point rather than the path's tangent at the nearest point: the tangent jumps by the corner angle as a
rollout's end crosses a corner, which made creeping towards a corner cost more than standing still.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from ...config import positive
from ...frames import wrap_angle
from .base import CriticContext, CriticResult

MIN_PURSUIT_M = 0.10
SEGMENT_M = 0.20          # the local path's polyline for distances: corners are cut by at most ~1 cm


@dataclass(frozen=True)
class PathAlignmentConfig:
    scale: float = 1.0
    distance_norm_m: float = 0.5
    heading_weight: float = 0.5
    heading_lookahead_m: float = 0.5
    samples: int = 4

    def __post_init__(self) -> None:
        positive("distance_norm_m", self.distance_norm_m)
        positive("heading_lookahead_m", self.heading_lookahead_m)
        positive("samples", self.samples)
        if self.scale < 0 or self.heading_weight < 0:
            raise ValueError("scale and heading_weight must be >= 0")


def _segment_d2(px: np.ndarray, py: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Squared distance from points (..., 1) to each segment of the polyline ``pts`` (M, 2) -> (..., M-1); a
    single point counts as a zero-length segment. Segments, not the resampled points: distances to points alone
    carry up to half a spacing of quantisation noise, enough to tip the choice between two straight speeds."""
    a = pts[:-1] if len(pts) > 1 else pts
    b = pts[1:] if len(pts) > 1 else pts
    ex, ey = b[:, 0] - a[:, 0], b[:, 1] - a[:, 1]
    len2 = np.maximum(ex * ex + ey * ey, 1e-18)
    t = np.clip(((px - a[:, 0]) * ex + (py - a[:, 1]) * ey) / len2, 0.0, 1.0)
    qx = a[:, 0] + t * ex - px
    qy = a[:, 1] + t * ey - py
    return qx * qx + qy * qy


def _decimate(pts: np.ndarray, spacing_m: float) -> np.ndarray:
    """Every point ~SEGMENT_M apart, and the last: distances to segments need few of them (a 4x cheaper cycle)."""
    step = max(1, int(round(SEGMENT_M / spacing_m)))
    if len(pts) <= step + 1:
        return pts
    return np.concatenate((pts[::step], pts[-1:])) if (len(pts) - 1) % step else pts[::step]


@numba.njit(cache=True, nogil=True)
def _align(xs, ys, yaws, idx, seg, pts, ahead, min_pursuit, dist_out, heading_out):  # pragma: no cover - compiled
    """Per rollout: the mean distance of its ``idx`` poses to the polyline ``seg`` (a single point counts as a
    zero-length segment), and |heading error| at its end towards the pursuit point ``ahead`` points beyond the
    path point ``pts`` nearest that end (0 within ``min_pursuit`` of it). The same arithmetic as the numpy
    reference ``_segment_d2`` + argmin, one pass, no temporaries (each segment's terms computed once)."""
    n_seg = max(seg.shape[0] - 1, 1)
    sa = np.empty((n_seg, 5))                   # ax, ay, ex, ey, max(|e|^2, 1e-18)
    for m in range(n_seg):
        ax, ay = seg[m, 0], seg[m, 1]
        bx, by = (seg[m + 1, 0], seg[m + 1, 1]) if seg.shape[0] > 1 else (ax, ay)
        ex, ey = bx - ax, by - ay
        sa[m, 0], sa[m, 1], sa[m, 2], sa[m, 3] = ax, ay, ex, ey
        sa[m, 4] = max(ex * ex + ey * ey, 1e-18)
    for k in range(xs.shape[0]):
        total = 0.0
        for i in range(idx.shape[0]):
            px, py = xs[k, idx[i]], ys[k, idx[i]]
            best = 1e300
            for m in range(n_seg):
                ax, ay, ex, ey = sa[m, 0], sa[m, 1], sa[m, 2], sa[m, 3]
                t = ((px - ax) * ex + (py - ay) * ey) / sa[m, 4]
                t = min(max(t, 0.0), 1.0)
                qx, qy = ax + t * ex - px, ay + t * ey - py
                best = min(best, qx * qx + qy * qy)
            total += math.sqrt(best)
        dist_out[k] = total / idx.shape[0]
        t_n = xs.shape[1] - 1
        ex, ey = xs[k, t_n], ys[k, t_n]
        near, best = 0, 1e300
        for m in range(pts.shape[0]):
            d2 = (ex - pts[m, 0]) ** 2 + (ey - pts[m, 1]) ** 2
            if d2 < best:
                near, best = m, d2
        j = min(near + ahead, pts.shape[0] - 1)
        to_x, to_y = pts[j, 0] - ex, pts[j, 1] - ey
        if math.hypot(to_x, to_y) > min_pursuit:
            err = yaws[k, t_n] - math.atan2(to_y, to_x)
            heading_out[k] = abs((err + math.pi) % (2.0 * math.pi) - math.pi)
        else:
            heading_out[k] = 0.0


@numba.njit(cache=True, nogil=True)
def _combine(dist, heading, distance_norm, heading_weight, out):  # pragma: no cover - compiled
    """``dist / distance_norm + heading_weight * heading / pi``, element by element as numpy evaluates it."""
    for k in range(dist.shape[0]):
        out[k] = dist[k] / distance_norm + heading_weight * heading[k] / math.pi


class PathAlignmentCritic:
    name = "path_alignment"

    def __init__(self, config: PathAlignmentConfig = PathAlignmentConfig()) -> None:
        self.config = config
        self.scale = config.scale
        self._index: dict[int, np.ndarray] = {}

    def evaluate(self, ctx: CriticContext) -> CriticResult:
        r = ctx.rollouts
        idx = self._sample_index(r.t_s.shape[0])
        pts = np.ascontiguousarray(ctx.local_path.points, dtype=np.float64)          # (M, 2)
        seg = np.ascontiguousarray(_decimate(pts, ctx.local_path.spacing_m))
        ahead = math.ceil(self.config.heading_lookahead_m / ctx.local_path.spacing_m)
        dist = np.empty(len(r))
        heading_err = np.empty(len(r))
        _align(r.x_m, r.y_m, r.yaw_rad, idx, seg, pts, ahead, MIN_PURSUIT_M, dist, heading_err)
        cost = np.empty(len(r))
        _combine(dist, heading_err, float(self.config.distance_norm_m), float(self.config.heading_weight), cost)
        return CriticResult(cost)

    def _sample_index(self, t_n: int) -> np.ndarray:
        """The poses whose distance to the path is averaged (kept per rollout length: the same every cycle)."""
        idx = self._index.get(t_n)
        if idx is None:
            idx = np.unique(np.linspace(0, t_n - 1, self.config.samples).round().astype(np.int64))
            self._index[t_n] = idx
        return idx

    def reference(self, ctx: CriticContext) -> np.ndarray:
        """The same cost in plain numpy (kept for the test that checks the kernel against it)."""
        r = ctx.rollouts
        t_n = r.t_s.shape[0]
        idx = np.unique(np.linspace(0, t_n - 1, self.config.samples).round().astype(np.int64))
        pts = ctx.local_path.points
        px = r.x_m[:, idx, None]
        py = r.y_m[:, idx, None]
        dist = np.sqrt(_segment_d2(px, py, _decimate(pts, ctx.local_path.spacing_m)).min(axis=2)).mean(axis=1)
        dx = r.x_m[:, -1, None] - pts[None, :, 0]
        dy = r.y_m[:, -1, None] - pts[None, :, 1]
        ahead = int(np.ceil(self.config.heading_lookahead_m / ctx.local_path.spacing_m))
        pursuit = pts[np.minimum((dx * dx + dy * dy).argmin(axis=1) + ahead, len(pts) - 1)]
        to_x = pursuit[:, 0] - r.x_m[:, -1]
        to_y = pursuit[:, 1] - r.y_m[:, -1]
        heading_err = np.abs(wrap_angle(r.yaw_rad[:, -1] - np.arctan2(to_y, to_x)))
        heading_err = np.where(np.hypot(to_x, to_y) > MIN_PURSUIT_M, heading_err, 0.0)
        return dist / self.config.distance_norm_m + self.config.heading_weight * heading_err / np.pi

    def observe(self, chosen_v_mps, chosen_omega_radps, pose, now_s) -> None:
        pass
