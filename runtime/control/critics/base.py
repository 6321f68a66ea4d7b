"""What every critic sees and returns.

A critic maps the cycle's rollouts to one cost per trajectory (>= 0, lower is better, roughly 0..1 so scales
compare) and may veto some; the controller adds ``scale * cost`` over the critics and picks the cheapest legal
trajectory. A veto carries the critic's name, so a rejected trajectory always says why.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from ...messages import Pose2D
from ...robot import RobotGeometry
from ..local_path import LocalPath


@dataclass(frozen=True)
class Rollouts:
    """K constant-(v, omega) trajectories sampled at T times after now; poses are (K, T) arrays in odom."""
    v_mps: np.ndarray        # (K,)
    omega_radps: np.ndarray  # (K,)
    t_s: np.ndarray          # (T,) seconds after now, increasing, t_s[-1] = horizon
    x_m: np.ndarray
    y_m: np.ndarray
    yaw_rad: np.ndarray

    def __len__(self) -> int:
        return int(self.v_mps.shape[0])


@dataclass(frozen=True)
class CriticContext:
    rollouts: Rollouts
    pose: Pose2D
    velocity: tuple[float, float]     # measured (v_mps, omega_radps)
    obstacle_dist_m: np.ndarray       # (K, T) centre-to-nearest-obstacle distance at each pose (0 once colliding)
    local_path: LocalPath
    robot: RobotGeometry
    now_s: float
    pose_cost: np.ndarray | None = None      # (K, T) uint8 planner cost under each pose's centre (255 after a hit)
    padding_hits: np.ndarray | None = None   # (K,) poses inside the nominal padding; None when the start is clear
    start_dist_m: float = math.inf           # centre-to-nearest-obstacle distance at the current pose


@dataclass(frozen=True)
class CriticResult:
    cost: np.ndarray                  # (K,) float64 >= 0
    veto: np.ndarray | None = None    # (K,) bool, True = this critic forbids the trajectory


class Critic(Protocol):
    name: str
    scale: float

    def evaluate(self, ctx: CriticContext) -> CriticResult: ...

    def observe(self, chosen_v_mps: float, chosen_omega_radps: float, pose: Pose2D, now_s: float) -> None:
        """Told the command actually chosen (only stateful critics care)."""
