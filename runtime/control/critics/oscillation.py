"""Oscillation: once the robot has reversed its turning (or driving) direction, discourage reversing back until it
has actually moved on.

The controller's only state. After the chosen command flips the sign of omega (left <-> right) or of v
(forward <-> reverse), trajectories with the old sign cost 1 until the robot has travelled ``reset_distance_m``
or turned ``reset_angle_rad`` from where the flip happened (or ``reset_time_s`` passed, so a robot that is stuck
anyway gets its full choice back). Signs count only beyond small dead bands, so a straight trajectory (omega ~ 0)
never flips anything. A penalty, not a veto (nav2's DWB vetoes): a boxed-in robot must still be allowed to back
out the way it came.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ...config import positive
from ...frames import wrap_angle
from ...messages import Pose2D
from .base import CriticContext, CriticResult


@dataclass(frozen=True)
class OscillationConfig:
    scale: float = 0.5
    v_deadband_mps: float = 0.02
    omega_deadband_radps: float = 0.05
    reset_distance_m: float = 0.25
    reset_angle_rad: float = 0.5
    reset_time_s: float = 5.0

    def __post_init__(self) -> None:
        for name in ("reset_distance_m", "reset_angle_rad", "reset_time_s"):
            positive(name, getattr(self, name))
        if self.scale < 0 or self.v_deadband_mps < 0 or self.omega_deadband_radps < 0:
            raise ValueError("scale and dead bands must be >= 0")


def _sign(x: float, deadband: float) -> int:
    return 1 if x > deadband else (-1 if x < -deadband else 0)


class OscillationCritic:
    name = "oscillation"

    def __init__(self, config: OscillationConfig = OscillationConfig()) -> None:
        self.config = config
        self.scale = config.scale
        self.reset()

    def reset(self) -> None:
        self._v_sign = 0
        self._w_sign = 0
        self._banned_v = 0          # sign of v that would undo the last flip (0 = none)
        self._banned_w = 0
        self._flip_pose: Pose2D | None = None
        self._flip_s = 0.0

    @property
    def banned(self) -> tuple[int, int]:
        """(sign of v, sign of omega) currently penalised; 0 where none."""
        return self._banned_v, self._banned_w

    def evaluate(self, ctx: CriticContext) -> CriticResult:
        c = self.config
        r = ctx.rollouts
        cost = np.zeros(len(r))
        if self._banned_w:
            cost += (np.sign(r.omega_radps) == self._banned_w) & (np.abs(r.omega_radps) > c.omega_deadband_radps)
        if self._banned_v:
            cost += (np.sign(r.v_mps) == self._banned_v) & (np.abs(r.v_mps) > c.v_deadband_mps)
        return CriticResult(np.minimum(cost, 1.0))

    def observe(self, chosen_v_mps: float, chosen_omega_radps: float, pose: Pose2D, now_s: float) -> None:
        c = self.config
        if self._flip_pose is not None and self._moved_on(pose, now_s):
            self._banned_v = self._banned_w = 0
            self._flip_pose = None
        v_sign = _sign(chosen_v_mps, c.v_deadband_mps)
        w_sign = _sign(chosen_omega_radps, c.omega_deadband_radps)
        if v_sign and self._v_sign and v_sign != self._v_sign:
            self._banned_v = self._v_sign
            self._flip_pose, self._flip_s = pose, now_s
        if w_sign and self._w_sign and w_sign != self._w_sign:
            self._banned_w = self._w_sign
            self._flip_pose, self._flip_s = pose, now_s
        self._v_sign = v_sign or self._v_sign
        self._w_sign = w_sign or self._w_sign

    def _moved_on(self, pose: Pose2D, now_s: float) -> bool:
        f = self._flip_pose
        c = self.config
        return (math.hypot(pose.x_m - f.x_m, pose.y_m - f.y_m) >= c.reset_distance_m
                or abs(wrap_angle(pose.yaw_rad - f.yaw_rad)) >= c.reset_angle_rad
                or now_s - self._flip_s >= c.reset_time_s)
