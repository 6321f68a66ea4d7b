"""Goal distance: make progress towards the carrot (the local path's end, the goal itself once it is closer).

Cost is the distance from the rollout's end to the carrot, over the farthest the robot could get in one horizon
plus the lookahead, so it stays within about 0..1. A trajectory that overshoots a near goal ends farther from it,
so this critic is also what slows the robot down at the end of a path (with forward_preference's slowdown).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from .base import CriticContext, CriticResult


@dataclass(frozen=True)
class GoalDistanceConfig:
    scale: float = 1.0

    def __post_init__(self) -> None:
        if self.scale < 0:
            raise ValueError("scale must be >= 0")


class GoalDistanceCritic:
    name = "goal_distance"

    def __init__(self, config: GoalDistanceConfig = GoalDistanceConfig()) -> None:
        self.config = config
        self.scale = config.scale

    def evaluate(self, ctx: CriticContext) -> CriticResult:
        r = ctx.rollouts
        cx, cy = (float(c) for c in ctx.local_path.carrot)
        start = float(np.hypot(ctx.pose.x_m - cx, ctx.pose.y_m - cy))    # libm's hypot (CPython's math.hypot
                                                                           # rounds its own way)
        norm = max(ctx.robot.max_v_mps * float(r.t_s[-1]) + start, 1e-6)
        out = np.empty(len(r))
        _end_distance(np.ascontiguousarray(r.x_m), np.ascontiguousarray(r.y_m), cx, cy, norm, out)
        return CriticResult(out)

    def reference(self, ctx: CriticContext) -> np.ndarray:
        """The same cost in plain numpy (the kernel must equal it bit for bit)."""
        r = ctx.rollouts
        cx, cy = ctx.local_path.carrot
        d = np.hypot(r.x_m[:, -1] - cx, r.y_m[:, -1] - cy)
        start = np.hypot(ctx.pose.x_m - cx, ctx.pose.y_m - cy)
        norm = max(ctx.robot.max_v_mps * float(r.t_s[-1]) + start, 1e-6)
        return d / norm

    def observe(self, chosen_v_mps, chosen_omega_radps, pose, now_s) -> None:
        pass


@numba.njit(cache=True, nogil=True)
def _end_distance(xs, ys, cx, cy, norm, out):  # pragma: no cover - compiled
    """hypot(end - carrot) / norm per rollout (libm's hypot, as numpy's)."""
    t = xs.shape[1] - 1
    for k in range(xs.shape[0]):
        out[k] = math.hypot(xs[k, t] - cx, ys[k, t] - cy) / norm
