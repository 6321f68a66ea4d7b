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

from dataclasses import dataclass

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


class PathAlignmentCritic:
    name = "path_alignment"

    def __init__(self, config: PathAlignmentConfig = PathAlignmentConfig()) -> None:
        self.config = config
        self.scale = config.scale

    def evaluate(self, ctx: CriticContext) -> CriticResult:
        r = ctx.rollouts
        t_n = r.t_s.shape[0]
        idx = np.unique(np.linspace(0, t_n - 1, self.config.samples).round().astype(np.int64))
        pts = ctx.local_path.points                                   # (M, 2)
        px = r.x_m[:, idx, None]                                      # (K, S, 1)
        py = r.y_m[:, idx, None]
        dist = np.sqrt(_segment_d2(px, py, _decimate(pts, ctx.local_path.spacing_m)).min(axis=2)).mean(axis=1)
        dx = r.x_m[:, -1, None] - pts[None, :, 0]                     # (K, M) rollout ends to path points
        dy = r.y_m[:, -1, None] - pts[None, :, 1]
        ahead = int(np.ceil(self.config.heading_lookahead_m / ctx.local_path.spacing_m))
        pursuit = pts[np.minimum((dx * dx + dy * dy).argmin(axis=1) + ahead, len(pts) - 1)]   # (K, 2)
        to_x = pursuit[:, 0] - r.x_m[:, -1]
        to_y = pursuit[:, 1] - r.y_m[:, -1]
        heading_err = np.abs(wrap_angle(r.yaw_rad[:, -1] - np.arctan2(to_y, to_x)))
        # at the path's end the pursuit point is the goal itself, which has no heading to align with
        heading_err = np.where(np.hypot(to_x, to_y) > MIN_PURSUIT_M, heading_err, 0.0)
        cost = dist / self.config.distance_norm_m + self.config.heading_weight * heading_err / np.pi
        return CriticResult(cost)

    def observe(self, chosen_v_mps, chosen_omega_radps, pose, now_s) -> None:
        pass
