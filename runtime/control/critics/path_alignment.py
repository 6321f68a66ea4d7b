"""Path alignment: stay on the planned path and face along it.

Two terms, both against the local path (the stretch ahead of the robot): the mean distance from the rollout's
sample points (``samples`` of them, evenly spaced in time) to the nearest path point, over ``distance_norm_m``; and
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
        dx = r.x_m[:, idx, None] - pts[None, None, :, 0]              # (K, S, M)
        dy = r.y_m[:, idx, None] - pts[None, None, :, 1]
        d2 = dx * dx + dy * dy
        dist = np.sqrt(d2.min(axis=2)).mean(axis=1)
        ahead = int(np.ceil(self.config.heading_lookahead_m / ctx.local_path.spacing_m))
        pursuit = pts[np.minimum(d2[:, -1, :].argmin(axis=1) + ahead, len(pts) - 1)]        # (K, 2)
        to_x = pursuit[:, 0] - r.x_m[:, -1]
        to_y = pursuit[:, 1] - r.y_m[:, -1]
        heading_err = np.abs(wrap_angle(r.yaw_rad[:, -1] - np.arctan2(to_y, to_x)))
        # at the path's end the pursuit point is the goal itself, which has no heading to align with
        heading_err = np.where(np.hypot(to_x, to_y) > MIN_PURSUIT_M, heading_err, 0.0)
        cost = dist / self.config.distance_norm_m + self.config.heading_weight * heading_err / np.pi
        return CriticResult(cost)

    def observe(self, chosen_v_mps, chosen_omega_radps, pose, now_s) -> None:
        pass
