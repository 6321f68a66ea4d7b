"""Inflation: keep the robot's centre where the planner would put it.

The planner plans on the map stage's inflated grid (``MapSnapshot.cost``: a ramp 0..252 from the circumscribed
radius in to the lethal edge, 254 lethal, 255 unknown); DWA's arcs cut corners and drift off the path, and without
this critic nothing stops them from carrying the centre into the lethal band, where the padded footprint soon
touches a wall and the next cycles have nothing legal. A trajectory costs ``lethal_penalty`` times the fraction
of its poses on lethal or unknown cells, plus ``ramp_weight`` times the mean ramp value (over 252) of its poses.
The ramp term is a tie-breaker only: the path already keeps to low-cost cells, and a ramp (or clearance) term
strong enough to matter makes standing still in front of a doorway cheaper than driving through it. A penalty,
not a veto: in a doorway the planner's free corridor is a cell or two wide and constant-curvature arcs cannot all
stay inside it; the exact footprint check remains the safety. A robot already inside the band pays least for the
trajectory that leaves it soonest, so the same term is what gets it out.
"""
from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from ..rowmean import row_mean
from .base import CriticContext, CriticResult

RAMP_TOP = 252           # MapSnapshot.cost: 0..252 ramp, 254 lethal, 255 unknown


@dataclass(frozen=True)
class InflationConfig:
    scale: float = 1.0
    lethal_penalty: float = 2.0      # per unit fraction of a trajectory's poses on lethal or unknown cells
    ramp_weight: float = 0.1         # times the mean ramp value (0..1) of its poses

    def __post_init__(self) -> None:
        if self.scale < 0 or self.lethal_penalty < 0 or self.ramp_weight < 0:
            raise ValueError("scale, lethal_penalty and ramp_weight must be >= 0")


class InflationCritic:
    name = "inflation"

    def __init__(self, config: InflationConfig = InflationConfig()) -> None:
        self.config = config
        self.scale = config.scale

    def evaluate(self, ctx: CriticContext) -> CriticResult:
        if ctx.pose_cost is None:
            return CriticResult(np.zeros(len(ctx.rollouts)))
        cost = np.ascontiguousarray(ctx.pose_cost, dtype=np.uint8)
        out = np.empty(cost.shape[0])
        _inflation_cost(cost, float(self.config.ramp_weight), float(self.config.lethal_penalty), 1.0 / RAMP_TOP, out)
        return CriticResult(out)

    def reference(self, ctx: CriticContext) -> np.ndarray:
        """The same cost in plain numpy (the kernel must equal it bit for bit)."""
        c = ctx.pose_cost
        blocked = c > RAMP_TOP
        ramp = np.where(blocked, 1.0, c * (1.0 / RAMP_TOP))
        return self.config.ramp_weight * ramp.mean(axis=1) + self.config.lethal_penalty * blocked.mean(axis=1)

    def observe(self, chosen_v_mps, chosen_omega_radps, pose, now_s) -> None:
        pass


@numba.njit(cache=True, nogil=True)
def _inflation_cost(cost, ramp_weight, lethal_penalty, inv_top, out):  # pragma: no cover - compiled
    """``ramp_weight * mean(ramp) + lethal_penalty * mean(blocked)`` per row, in numpy's summation order (the
    blocked fraction is a count of ones: exact in any order)."""
    k_n, t_n = cost.shape
    row = np.empty(t_n)
    for k in range(k_n):
        blocked = 0
        for t in range(t_n):
            c = cost[k, t]
            if c > RAMP_TOP:
                row[t] = 1.0
                blocked += 1
            else:
                row[t] = np.float64(c) * inv_top
        out[k] = ramp_weight * row_mean(row, t_n) + lethal_penalty * ((0.0 + blocked) / t_n)
