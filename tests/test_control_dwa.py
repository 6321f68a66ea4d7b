"""The dynamic window and the rollouts."""
from __future__ import annotations

import math

import numpy as np
import pytest

from runtime.config import ConfigError, from_dict
from runtime.control import ControllerConfig, velocity_window
from runtime.control.dwa import TrajectoryGenerator, sample_velocities, sample_velocities_reference
from runtime.control.local_path import LocalPath, resample
from runtime.messages import Pose2D
from runtime.robot import RobotGeometry

ROBOT = RobotGeometry()
DT = 0.05


def test_window_from_rest_is_what_one_period_of_acceleration_allows():
    w = velocity_window(ROBOT, 0.0, 0.0, DT)
    assert w.v_max_mps == pytest.approx(ROBOT.max_accel_mps2 * DT)
    assert w.v_min_mps == pytest.approx(-ROBOT.max_decel_mps2 * DT)
    assert w.omega_max_radps == pytest.approx(ROBOT.max_alpha_radps2 * DT)
    assert w.omega_min_radps == pytest.approx(-ROBOT.max_alpha_radps2 * DT)


def test_window_is_clipped_to_the_limits_and_never_empty():
    top = velocity_window(ROBOT, ROBOT.max_v_mps, ROBOT.max_omega_radps, DT)
    assert top.v_max_mps == ROBOT.max_v_mps and top.omega_max_radps == ROBOT.max_omega_radps
    assert top.v_min_mps == pytest.approx(ROBOT.max_v_mps - ROBOT.max_decel_mps2 * DT)
    back = velocity_window(ROBOT, -ROBOT.max_reverse_mps, 0.0, DT)
    assert back.v_min_mps == -ROBOT.max_reverse_mps
    assert back.v_max_mps == pytest.approx(-ROBOT.max_reverse_mps + ROBOT.max_decel_mps2 * DT)
    wild = velocity_window(ROBOT, 2.5, -9.0, DT)              # a measurement beyond the limits
    assert wild.v_min_mps < wild.v_max_mps == ROBOT.max_v_mps
    assert wild.omega_min_radps == -ROBOT.max_omega_radps < wild.omega_max_radps


def test_samples_cover_the_window_add_straight_and_current_but_never_stop():
    w = velocity_window(ROBOT, 0.02, 0.01, DT)
    v, om = sample_velocities(w, 5, 7, (0.02, 0.01))
    assert all(w.contains(a, b) for a, b in zip(v, om))
    assert not np.any((v == 0.0) & (om == 0.0))
    assert np.any((v == 0.02) & (om == 0.01))                 # holding course
    assert np.any((v == 0.0) & (om != 0.0))                   # rotation in place
    assert np.any((v > 0.0) & (om == 0.0))                    # straight ahead
    assert v.max() == pytest.approx(w.v_max_mps) and om.min() == pytest.approx(w.omega_min_radps)


def test_fine_omega_adds_gentle_turns_beside_the_current_one_and_nothing_outside_the_window():
    """Driving straight along a wall, the grid's smallest turn is 0.21 rad/s; the fine samples add 0.07 and 0.14
    either side of the current omega (so, inside the window, it adds exactly those), compiled as in numpy."""
    rng = np.random.default_rng(7)
    for _ in range(200):
        v0, w0 = rng.uniform(-0.3, 1.0), rng.choice([0.0, rng.uniform(-1.5, 1.5)])
        w = velocity_window(ROBOT, v0, w0, 0.5)
        plain = sample_velocities(w, 9, 15, (v0, w0))
        v, om = sample_velocities(w, 9, 15, (v0, w0), (0.07, 0.14))
        assert all(np.array_equal(a, b) for a, b in zip((v, om), sample_velocities_reference(w, 9, 15, (v0, w0),
                                                                                             (0.07, 0.14))))
        assert all(w.contains(a, b) for a, b in zip(v, om))
        extra = {x for x in (w0 - 0.14, w0 - 0.07, w0 + 0.07, w0 + 0.14)
                 if w.omega_min_radps <= x <= w.omega_max_radps} - set(np.unique(plain[1]).tolist())
        assert set(np.unique(om).tolist()) - set(np.unique(plain[1]).tolist()) == extra
    straight = velocity_window(ROBOT, 0.3, 0.0, 0.5)
    om = np.unique(sample_velocities(straight, 9, 15, (0.3, 0.0), (0.07, 0.14))[1])
    assert np.min(np.abs(om[om != 0.0])) == pytest.approx(0.07)


@pytest.mark.parametrize("v,omega", [(0.8, 0.0), (0.5, 1.2), (-0.2, -0.7), (0.0, 1.5), (0.6, 1e-9)])
def test_rollouts_match_numerical_integration(v, omega):
    pose = Pose2D(0.0, 1.0, -2.0, 0.7)
    gen = TrajectoryGenerator(ROBOT, 1.5, 0.05)
    r = gen.rollouts(pose, np.array([v]), np.array([omega]))
    # integrate the unicycle with tiny Euler steps up to each sample time
    x, y, yaw, t = pose.x_m, pose.y_m, pose.yaw_rad, 0.0
    h = 1e-4
    for k, t_k in enumerate(r.t_s):
        while t < t_k - 1e-12:
            step = min(h, t_k - t)
            x += v * step * math.cos(yaw + 0.5 * omega * step)
            y += v * step * math.sin(yaw + 0.5 * omega * step)
            yaw += omega * step
            t += step
        assert r.x_m[0, k] == pytest.approx(x, abs=1e-6)
        assert r.y_m[0, k] == pytest.approx(y, abs=1e-6)
        assert r.yaw_rad[0, k] == pytest.approx(yaw, abs=1e-9)


def test_no_footprint_point_moves_more_than_the_spacing_between_samples():
    gen = TrajectoryGenerator(ROBOT, 1.5, 0.05)
    v = np.array([1.0, 0.3, 0.0, -0.3])
    om = np.array([0.0, 1.5, -1.5, 0.4])
    r = gen.rollouts(Pose2D(0.0, 0.0, 0.0, 0.0), v, om)
    corners = np.array([(0.306, 0.29), (-0.306, 0.29), (-0.306, -0.29), (0.306, -0.29)])
    xs = np.concatenate((np.zeros((4, 1)), r.x_m), axis=1)
    ys = np.concatenate((np.zeros((4, 1)), r.y_m), axis=1)
    yaws = np.concatenate((np.zeros((4, 1)), r.yaw_rad), axis=1)
    for cx, cy in corners:
        px = xs + np.cos(yaws) * cx - np.sin(yaws) * cy
        py = ys + np.sin(yaws) * cx + np.cos(yaws) * cy
        assert np.hypot(np.diff(px, axis=1), np.diff(py, axis=1)).max() <= 0.05 + 1e-9
    assert r.t_s[-1] == pytest.approx(1.5)


def test_local_path_resampling_and_carrot():
    xy = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 2.0]])
    dense = resample(xy, 0.05)
    assert np.hypot(*np.diff(dense, axis=0).T).max() <= 0.05 + 1e-9
    assert dense[-1] == pytest.approx((2.0, 2.0))
    local = LocalPath.of(xy, 1.0, 0.1, lookahead_m=1.5, spacing_m=0.05)
    assert local.points[0] == pytest.approx((1.0, 0.0), abs=0.03)
    assert local.carrot == pytest.approx((2.0, 0.5), abs=0.06)          # 1.5 m along the path from (1, 0)
    assert local.remaining_m == pytest.approx(3.0, abs=0.05)
    assert local.offset_m == pytest.approx(0.1, abs=0.01)
    single = LocalPath.of(np.array([[3.0, 4.0]]), 0.0, 0.0, 1.5, 0.05)
    assert single.carrot == pytest.approx((3.0, 4.0)) and single.remaining_m == 0.0


def test_controller_config_from_toml_tables():
    cfg = from_dict(ControllerConfig, {"horizon_s": 2, "oscillation": {"scale": 0.0}})
    assert cfg.horizon_s == 2.0 and cfg.oscillation.scale == 0.0
    with pytest.raises(ConfigError, match="clearance.comfort_m"):
        from_dict(ControllerConfig, {"clearance": {"comfort_m": "far"}})
    with pytest.raises(ConfigError, match="v_samples"):
        from_dict(ControllerConfig, {"v_samples": 1})
    assert from_dict(ControllerConfig, {"fine_omega_radps": [0.05]}).fine_omega_radps == (0.05,)
    assert from_dict(ControllerConfig, {"fine_omega_radps": []}).fine_omega_radps == ()
    with pytest.raises(ConfigError, match="fine_omega_radps"):
        from_dict(ControllerConfig, {"fine_omega_radps": [0.1, -0.1]})
