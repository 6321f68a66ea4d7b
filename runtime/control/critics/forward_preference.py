"""Forward preference: drive forwards, at the speed the situation wants.

The wanted speed is ``max_v`` until the goal is within ``slowdown_radius_m`` (path length), then falls in
proportion to the remaining distance. A forward trajectory costs its speed error over ``max_v``; a reversing one
costs that plus ``reverse_penalty`` (the Scout-Mini has no rear sensing beyond the lidar, so reversing is a last
resort, not forbidden).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ...config import positive
from .base import CriticContext, CriticResult


@dataclass(frozen=True)
class ForwardPreferenceConfig:
    scale: float = 0.4
    slowdown_radius_m: float = 0.8
    reverse_penalty: float = 1.0

    def __post_init__(self) -> None:
        positive("slowdown_radius_m", self.slowdown_radius_m)
        if self.scale < 0 or self.reverse_penalty < 0:
            raise ValueError("scale and reverse_penalty must be >= 0")


class ForwardPreferenceCritic:
    name = "forward_preference"

    def __init__(self, config: ForwardPreferenceConfig = ForwardPreferenceConfig()) -> None:
        self.config = config
        self.scale = config.scale

    def wanted_speed(self, ctx: CriticContext) -> float:
        remaining = ctx.local_path.remaining_m + ctx.local_path.offset_m
        return ctx.robot.max_v_mps * min(1.0, remaining / self.config.slowdown_radius_m)

    def evaluate(self, ctx: CriticContext) -> CriticResult:
        v = ctx.rollouts.v_mps
        max_v = ctx.robot.max_v_mps
        cost = np.abs(v - self.wanted_speed(ctx)) / max_v
        cost = np.where(v < 0.0, cost + self.config.reverse_penalty, cost)
        return CriticResult(cost)

    def observe(self, chosen_v_mps, chosen_omega_radps, pose, now_s) -> None:
        pass
