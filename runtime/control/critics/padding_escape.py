"""Padding escape: a robot that stands inside its footprint padding should leave it.

The controller never lets a rollout go deeper into the padding than the robot already is (it checks the rollouts
at the padding the current pose clears, see controller.py), so a robot pushed inside by a map update or odometry
can still move. This critic is what makes it move *out*: when the start is inside the nominal padding, a trajectory
costs the fraction of its poses whose nominally padded rectangle still touches an obstacle. The same measure prices
the nominal padding where the controller squeezes (rollouts checked at ``squeeze_padding_m`` because only creeps
clear the nominal padding: a door as wide as the padded footprint in its points): one that enters the padding pays
for its poses inside instead of being forbidden. Zero for everyone when the rollouts are checked at the nominal
padding (the usual case: no extra footprint checks are run then).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .base import CriticContext, CriticResult


@dataclass(frozen=True)
class PaddingEscapeConfig:
    scale: float = 1.0

    def __post_init__(self) -> None:
        if self.scale < 0:
            raise ValueError("scale must be >= 0")


class PaddingEscapeCritic:
    name = "padding_escape"

    def __init__(self, config: PaddingEscapeConfig = PaddingEscapeConfig()) -> None:
        self.config = config
        self.scale = config.scale

    def evaluate(self, ctx: CriticContext) -> CriticResult:
        if ctx.padding_hits is None:
            return CriticResult(np.zeros(len(ctx.rollouts)))
        return CriticResult(ctx.padding_hits / float(ctx.rollouts.t_s.shape[0]))

    def observe(self, chosen_v_mps, chosen_omega_radps, pose, now_s) -> None:
        pass
