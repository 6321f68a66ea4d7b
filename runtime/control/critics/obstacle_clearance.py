"""Obstacle clearance: prefer trajectories that keep the body away from walls.

Clearance of a pose is its centre-to-obstacle distance minus the footprint's inscribed radius: a cheap,
direction-blind margin. Collisions themselves are the footprint check's job (exact rectangle); this critic only
grades the legal ones. A pose costs 1 at zero clearance, falling linearly to 0 at ``comfort_m``; a trajectory costs
the mean over its poses. The mean, not the minimum: with the minimum, a robot standing before a doorway scores
better stopped (its clearance now) than creeping through (the doorway's), and DWA stalls there. For the same
reason the scale is small (a tie-breaker, as nav2 DWB's BaseObstacle critic is): from rest the window allows only
a few cm/s, so progress can buy little, and a stronger clearance term kept the robot standing, aligned with its
path, in front of a narrowing it had to drive through (closed-loop runs, 2025-12).
"""
from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from ...config import positive
from ..rowmean import row_mean
from .base import CriticContext, CriticResult


@dataclass(frozen=True)
class ObstacleClearanceConfig:
    scale: float = 0.1
    comfort_m: float = 0.30          # clearance beyond which a trajectory is not penalised

    def __post_init__(self) -> None:
        positive("comfort_m", self.comfort_m)
        if self.scale < 0:
            raise ValueError("scale must be >= 0")


class ObstacleClearanceCritic:
    name = "obstacle_clearance"

    def __init__(self, config: ObstacleClearanceConfig = ObstacleClearanceConfig()) -> None:
        self.config = config
        self.scale = config.scale

    def evaluate(self, ctx: CriticContext) -> CriticResult:
        dist = np.ascontiguousarray(ctx.obstacle_dist_m, dtype=np.float64)
        out = np.empty(dist.shape[0])
        _clearance_cost(dist, float(ctx.robot.inscribed_radius_m), float(self.config.comfort_m), out)
        return CriticResult(out)

    def reference(self, ctx: CriticContext) -> np.ndarray:
        """The same cost in plain numpy (the kernel must equal it bit for bit)."""
        clearance = ctx.obstacle_dist_m - ctx.robot.inscribed_radius_m
        return np.clip(1.0 - clearance / self.config.comfort_m, 0.0, 1.0).mean(axis=1)

    def observe(self, chosen_v_mps, chosen_omega_radps, pose, now_s) -> None:
        pass


@numba.njit(cache=True, nogil=True)
def _clearance_cost(dist, inscribed, comfort, out):  # pragma: no cover - compiled
    """``clip(1 - (dist - inscribed) / comfort, 0, 1).mean(axis=1)`` with numpy's clip and summation order."""
    k_n, t_n = dist.shape
    row = np.empty(t_n)
    for k in range(k_n):
        for t in range(t_n):
            y = 1.0 - (dist[k, t] - inscribed) / comfort
            if y == y:                      # numpy's clip: max(y, 0) then min(., 1), NaN passes through
                y = y if y > 0.0 else 0.0
                y = y if y < 1.0 else 1.0
            row[t] = y
        out[k] = row_mean(row, t_n)
