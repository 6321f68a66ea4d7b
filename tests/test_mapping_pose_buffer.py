"""Odometry poses interpolated at any time (the placement of each beam)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from runtime.mapping.pose_buffer import PoseBuffer, PoseUnavailable
from runtime.messages import Pose2D


def buffer_of(*poses, **kw) -> PoseBuffer:
    buf = PoseBuffer(**kw)
    for p in poses:
        assert buf.add(Pose2D(*p))
    return buf


def test_linear_interpolation_between_poses():
    buf = buffer_of((0.0, 0.0, 0.0, 0.0), (1.0, 2.0, -1.0, 1.0))
    xs, ys, yaws = buf.at_many(np.array([0.0, 0.25, 1.0]))
    np.testing.assert_allclose(xs, [0.0, 0.5, 2.0])
    np.testing.assert_allclose(ys, [0.0, -0.25, -1.0])
    np.testing.assert_allclose(yaws, [0.0, 0.25, 1.0])
    p = buf.at(0.5)
    assert (p.x_m, p.y_m, p.yaw_rad, p.stamp_s) == pytest.approx((1.0, -0.5, 0.5, 0.5))


def test_yaw_interpolates_the_short_way_across_pi():
    buf = buffer_of((0.0, 0.0, 0.0, math.pi - 0.1), (1.0, 0.0, 0.0, -math.pi + 0.1))
    p = buf.at(0.5)
    assert abs(abs(p.yaw_rad) - math.pi) < 1e-9         # through pi, not through 0
    assert math.cos(buf.at(0.25).yaw_rad) < -0.99


def test_short_extrapolation_and_limits():
    buf = buffer_of((0.0, 0.0, 0.0, 0.0), (0.02, 0.02, 0.0, 0.0), max_extrapolation_s=0.15)
    assert buf.at(0.12).x_m == pytest.approx(0.12)      # constant velocity past the newest pose
    with pytest.raises(PoseUnavailable):
        buf.at(0.2)
    with pytest.raises(PoseUnavailable):
        buf.at(-0.01)
    with pytest.raises(PoseUnavailable):
        PoseBuffer().at(0.0)


def test_out_of_order_and_non_finite_poses_are_rejected():
    buf = buffer_of((1.0, 0.0, 0.0, 0.0))
    assert not buf.add(Pose2D(0.5, 9.0, 9.0, 0.0))
    assert not buf.add(Pose2D(1.0, 9.0, 9.0, 0.0))
    assert not buf.add(Pose2D(2.0, math.nan, 0.0, 0.0))
    assert buf.rejected_out_of_order == 3 and len(buf) == 1
    assert buf.at(1.0).x_m == 0.0


def test_old_poses_leave_after_the_horizon():
    buf = PoseBuffer(horizon_s=1.0)
    for i in range(200):
        buf.add(Pose2D(i * 0.02, i * 0.02, 0.0, 0.0))
    assert len(buf) <= 52
    with pytest.raises(PoseUnavailable):
        buf.at(0.5)
    assert buf.at(3.5).x_m == pytest.approx(3.5)


def test_long_streams_keep_the_recent_window_exactly():
    buf = PoseBuffer(horizon_s=0.5, max_len=64)
    for i in range(5000):                     # many compactions of the preallocated columns
        t = i * 0.02
        assert buf.add(Pose2D(t, math.cos(t), math.sin(t), math.remainder(3.0 * t, 2 * math.pi)))
    assert len(buf) <= 27
    t = 4999 * 0.02 - 0.21
    p = buf.at(t)
    assert p.x_m == pytest.approx(math.cos(t), abs=1e-3) and p.y_m == pytest.approx(math.sin(t), abs=1e-3)
    assert math.cos(p.yaw_rad - 3.0 * t) == pytest.approx(1.0, abs=1e-3)
    big = PoseBuffer(horizon_s=math.inf, max_len=10_000)
    for i in range(3000):
        big.add(Pose2D(i * 0.02, i * 0.02, 0.0, 0.0))
    assert len(big) == 3000 and big.at(0.5).x_m == pytest.approx(0.5)
