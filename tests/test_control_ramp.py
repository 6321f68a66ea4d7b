"""Acceleration-aware rollouts: the robot's own ramp towards a target, then holding it."""
from __future__ import annotations

import math

import numpy as np
import pytest

from drivers.scout.command_gate import _ramp as gate_ramp
from runtime.control.dwa import TrajectoryGenerator, sample_velocities, velocity_window
from runtime.control.ramp import RampedTrajectoryGenerator
from runtime.messages import Pose2D
from runtime.robot import RobotGeometry

ROBOT = RobotGeometry()


def integrate(pose: Pose2D, start: tuple[float, float], target: tuple[float, float], times: np.ndarray,
              h: float = 1e-4) -> np.ndarray:
    """Independent reference: the command gate's ramp rule in 0.1 ms Euler steps, midpoint velocities."""
    x, y, yaw = pose.x_m, pose.y_m, pose.yaw_rad
    v, w = start
    t, out = 0.0, []
    for tk in times:
        while t < tk - 1e-12:
            dt = min(h, tk - t)
            nv = gate_ramp(v, target[0], dt, ROBOT.max_accel_mps2, ROBOT.max_decel_mps2)
            nw = gate_ramp(w, target[1], dt, ROBOT.max_alpha_radps2, ROBOT.max_alpha_radps2)
            vm, wm = 0.5 * (v + nv), 0.5 * (w + nw)
            x += vm * dt * math.cos(yaw + 0.5 * wm * dt)
            y += vm * dt * math.sin(yaw + 0.5 * wm * dt)
            yaw += wm * dt
            v, w, t = nv, nw, t + dt
        out.append((x, y, yaw))
    return np.array(out)


@pytest.mark.parametrize("start,target", [((0.0, 0.0), (0.5, 0.0)), ((0.0, 0.0), (0.0, 1.5)),
                                          ((0.0, 0.0), (0.3, 1.0)), ((0.8, -1.0), (-0.2, 1.2)),
                                          ((1.0, 0.0), (0.0, 0.0)), ((-0.3, 0.4), (0.6, -0.9))])
def test_ramped_rollouts_follow_the_gate_ramp_within_a_millimetre(start, target):
    pose = Pose2D(0.0, 1.0, -2.0, 0.7)
    gen = RampedTrajectoryGenerator(ROBOT, 1.5, 0.05)
    r = gen.rollouts(pose, start, np.array([target[0]]), np.array([target[1]]))
    ref = integrate(pose, start, target, r.t_s)
    assert np.abs(r.x_m[0] - ref[:, 0]).max() < 1e-3
    assert np.abs(r.y_m[0] - ref[:, 1]).max() < 1e-3
    assert np.abs(r.yaw_rad[0] - ref[:, 2]).max() < 1e-3


def test_at_the_target_already_a_ramped_rollout_is_the_constant_arc():
    pose = Pose2D(0.0, 0.3, 0.4, -1.0)
    v, w = np.array([0.6, -0.2, 0.0]), np.array([0.9, 0.0, 1.2])
    for k in range(3):
        ramped = RampedTrajectoryGenerator(ROBOT, 1.5, 0.05).rollouts(pose, (v[k], w[k]), v[k:k + 1], w[k:k + 1])
        const = TrajectoryGenerator(ROBOT, 1.5, 0.05).rollouts(pose, v[k:k + 1], w[k:k + 1])
        assert ramped.t_s.shape == const.t_s.shape
        assert np.allclose(ramped.x_m, const.x_m, atol=1e-9) and np.allclose(ramped.yaw_rad, const.yaw_rad, atol=1e-9)


def test_first_command_is_one_period_of_the_ramp_and_inside_the_one_period_window():
    gen = RampedTrajectoryGenerator(ROBOT, 1.5, 0.05)
    dt = 0.05
    rng = np.random.default_rng(3)
    for _ in range(200):
        v0, w0 = rng.uniform(-0.3, 1.0), rng.uniform(-1.5, 1.5)
        target = velocity_window(ROBOT, v0, w0, 0.5)
        v, w = sample_velocities(target, 5, 5, (v0, w0))
        window = velocity_window(ROBOT, v0, w0, dt)
        for vt, wt in zip(v, w):
            cv, cw = gen.first_command((v0, w0), vt, wt, dt)
            assert window.contains(cv, cw)
            assert cv == pytest.approx(gate_ramp(v0, vt, dt, ROBOT.max_accel_mps2, ROBOT.max_decel_mps2))
            # never past the target, and towards it
            assert abs(cv - vt) <= abs(v0 - vt) + 1e-12 and abs(cw - wt) <= abs(w0 - wt) + 1e-12


def test_sampling_keeps_footprint_travel_within_the_spacing():
    gen = RampedTrajectoryGenerator(ROBOT, 1.5, 0.05)
    v, w = np.array([1.0, 0.0, -0.3, 0.5]), np.array([0.0, 1.5, -1.5, 1.0])
    r = gen.rollouts(Pose2D(0.0, 0.0, 0.0, 0.0), (0.8, -1.2), v, w)
    corners = np.array([(0.306, 0.29), (-0.306, 0.29), (-0.306, -0.29), (0.306, -0.29)])
    xs = np.concatenate((np.zeros((4, 1)), r.x_m), axis=1)
    ys = np.concatenate((np.zeros((4, 1)), r.y_m), axis=1)
    yaws = np.concatenate((np.zeros((4, 1)), r.yaw_rad), axis=1)
    for cx, cy in corners:
        px = xs + np.cos(yaws) * cx - np.sin(yaws) * cy
        py = ys + np.sin(yaws) * cx + np.cos(yaws) * cy
        assert np.hypot(np.diff(px, axis=1), np.diff(py, axis=1)).max() <= 0.05 + 1e-9
