"""The trajectory generator: the dynamic window and constant-velocity rollouts, vectorised in numpy.

Window: the (v, omega) reachable from the measured velocity within one control period under the RobotGeometry
accel/decel limits, intersected with the exploration limits (max_v, max_reverse, max_omega). Rollouts: for each
sampled pair, poses along the arc at T times up to the horizon, in closed form (chord = v t sinc(omega t / 2) along
yaw0 + omega t / 2, exact for any omega including 0). T is chosen so no point of the footprint moves more than
``spacing_m`` between samples (|v| + |omega| * circumscribed radius), which makes the sampled collision test as good
as a swept one at map resolution.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..messages import Pose2D
from ..robot import RobotGeometry
from .critics.base import Rollouts


@dataclass(frozen=True)
class VelocityWindow:
    v_min_mps: float
    v_max_mps: float
    omega_min_radps: float
    omega_max_radps: float

    def contains(self, v_mps: float, omega_radps: float) -> bool:
        return (self.v_min_mps - 1e-12 <= v_mps <= self.v_max_mps + 1e-12
                and self.omega_min_radps - 1e-12 <= omega_radps <= self.omega_max_radps + 1e-12)


def velocity_window(robot: RobotGeometry, v_mps: float, omega_radps: float, dt_s: float) -> VelocityWindow:
    """What one control period can reach from (v, omega). A measured velocity outside the limits is clipped first,
    so the window is never empty."""
    v = min(max(v_mps, -robot.max_reverse_mps), robot.max_v_mps)
    w = min(max(omega_radps, -robot.max_omega_radps), robot.max_omega_radps)
    if v >= 0.0:       # slowing down forward uses the braking limit, speeding up the acceleration limit
        lo, hi = v - robot.max_decel_mps2 * dt_s, v + robot.max_accel_mps2 * dt_s
    else:
        lo, hi = v - robot.max_accel_mps2 * dt_s, v + robot.max_decel_mps2 * dt_s
    dw = robot.max_alpha_radps2 * dt_s
    return VelocityWindow(max(lo, -robot.max_reverse_mps), min(hi, robot.max_v_mps),
                          max(w - dw, -robot.max_omega_radps), min(w + dw, robot.max_omega_radps))


def _axis(lo: float, hi: float, n: int, current: float) -> np.ndarray:
    values = np.linspace(lo, hi, n)
    extra = [x for x in (0.0, current) if lo <= x <= hi]
    return np.unique(np.concatenate((values, extra)))


def sample_velocities(window: VelocityWindow, n_v: int, n_omega: int, current: tuple[float, float]
                      ) -> tuple[np.ndarray, np.ndarray]:
    """A grid over the window; exact 0 (straight, rotate in place) and the current velocity are added when inside
    it, so holding course is always a candidate. Standing still is not a candidate: it is what the controller
    does when no trajectory is legal, and it must say so (NoLegalTrajectory) rather than "choose" it."""
    vs = _axis(window.v_min_mps, window.v_max_mps, n_v, current[0])
    ws = _axis(window.omega_min_radps, window.omega_max_radps, n_omega, current[1])
    v, w = np.meshgrid(vs, ws, indexing="ij")
    v, w = v.ravel(), w.ravel()
    moving = (v != 0.0) | (w != 0.0)
    return v[moving], w[moving]


class TrajectoryGenerator:
    def __init__(self, robot: RobotGeometry, horizon_s: float, spacing_m: float) -> None:
        self.robot = robot
        self.horizon_s = horizon_s
        self.spacing_m = spacing_m

    def n_samples(self, v: np.ndarray, w: np.ndarray) -> int:
        reach = float(np.max(np.abs(v) + np.abs(w) * self.robot.circumscribed_radius_m, initial=0.0))
        return max(2, int(math.ceil(self.horizon_s * reach / self.spacing_m)))

    def rollouts(self, pose: Pose2D, v: np.ndarray, w: np.ndarray) -> Rollouts:
        t = np.linspace(self.horizon_s / self.n_samples(v, w), self.horizon_s, self.n_samples(v, w))
        half = 0.5 * w[:, None] * t[None, :]
        chord = v[:, None] * t[None, :] * np.sinc(half / np.pi)       # np.sinc(x) = sin(pi x) / (pi x)
        mid = pose.yaw_rad + half
        x = pose.x_m + chord * np.cos(mid)
        y = pose.y_m + chord * np.sin(mid)
        yaw = pose.yaw_rad + 2.0 * half
        return Rollouts(v_mps=v, omega_radps=w, t_s=t, x_m=x, y_m=y, yaw_rad=yaw)
