"""Odometry from 0x311 counters (skid-steer, exact arcs, wrap-around, resets), the 0x221 cross-check, calibration."""
from __future__ import annotations

import math

import pytest

from drivers.scout.odometry import MotionOdometry, WheelOdometry, calibrate_track_width

B = 0.5


def feed(odo: WheelOdometry, samples):
    for t, left, right in samples:
        odo.update(t, left, right)
    return odo


def arc_samples(v, w, seconds, start=(1000.0, -2000.0), dt=0.02, track=B):
    """Counters for constant (v, omega), from non-zero power-on values."""
    n = round(seconds / dt)
    return [(k * dt, start[0] + k * dt * (v - w * track / 2), start[1] + k * dt * (v + w * track / 2))
            for k in range(n + 1)]


def test_first_frame_is_the_reference():
    odo = WheelOdometry(B)
    upd = odo.update(0.0, 123.456, 654.321)
    assert (upd.pose.x_m, upd.pose.y_m, upd.pose.yaw_rad) == (0.0, 0.0, 0.0) and not upd.reset
    assert upd.pose.frame == "odom"


def test_straight_line():
    odo = feed(WheelOdometry(B), arc_samples(0.5, 0.0, 2.0))
    assert odo.x_m == pytest.approx(1.0, abs=1e-6) and odo.y_m == pytest.approx(0.0, abs=1e-9)
    assert odo.distance_m == pytest.approx(1.0, abs=1e-6)


def test_arc_matches_the_circle():
    v, w, secs = 0.4, 0.8, 3.0
    odo = feed(WheelOdometry(B), arc_samples(v, w, secs))
    yaw = w * secs
    r = v / w
    assert odo.yaw_total_rad == pytest.approx(yaw, abs=2e-3)       # counters are whole mm
    assert odo.x_m == pytest.approx(r * math.sin(yaw), abs=3e-3)
    assert odo.y_m == pytest.approx(r * (1 - math.cos(yaw)), abs=3e-3)


def test_spin_in_place_and_reverse():
    odo = feed(WheelOdometry(B), arc_samples(0.0, -1.0, math.pi))
    assert odo.pose.yaw_rad == pytest.approx(-math.pi, abs=2e-3) or odo.pose.yaw_rad == pytest.approx(math.pi, abs=2e-3)
    assert odo.yaw_total_rad == pytest.approx(-math.pi, abs=2e-3)
    assert math.hypot(odo.x_m, odo.y_m) < 1e-3 and odo.distance_m < 1e-3
    back = feed(WheelOdometry(B), arc_samples(-0.3, 0.0, 1.0))
    assert back.x_m == pytest.approx(-0.3, abs=1e-6) and back.distance_m == pytest.approx(0.3, abs=1e-6)


def test_int32_wrap_around_is_motion_not_a_reset():
    top = (2**31 - 5) / 1000.0                   # 5 mm below the int32 limit
    wrapped = (-(2**31) + 5) / 1000.0            # 10 mm later, wrapped
    odo = WheelOdometry(B)
    odo.update(0.0, top, top)
    upd = odo.update(0.02, wrapped, wrapped)
    assert not upd.reset and odo.resets == 0
    assert odo.x_m == pytest.approx(0.010, abs=1e-9)


def test_counter_reset_holds_the_pose_and_re_references():
    odo = feed(WheelOdometry(B), arc_samples(0.5, 0.0, 1.0, start=(500.0, 500.0)))
    x = odo.x_m
    upd = odo.update(1.02, 0.0, 0.0)             # power cycle: counters back to zero
    assert upd.reset and odo.resets == 1 and odo.x_m == x
    odo.update(1.04, 0.01, 0.01)                 # and it keeps counting from the new reference
    assert odo.x_m == pytest.approx(x + 0.01, abs=1e-9)


def test_a_long_gap_allows_a_long_step():
    odo = WheelOdometry(B)
    odo.update(0.0, 0.0, 0.0)
    upd = odo.update(2.0, 2.0, 2.0)              # 2 m in 2 s with frames lost: plausible, not a reset
    assert not upd.reset and odo.x_m == pytest.approx(2.0)


def test_motion_odometry_zero_order_hold():
    mo = MotionOdometry()
    for k in range(101):
        mo.update(k * 0.02, 0.5, 0.0)
    assert mo.x_m == pytest.approx(1.0) and mo.frames == 101
    mo2 = MotionOdometry(max_gap_s=0.5)
    mo2.update(0.0, 1.0, 0.0)
    mo2.update(1.0, 1.0, 0.0)                    # a 1 s hole is not bridged
    assert mo2.x_m == 0.0 and mo2.gaps == 1
    mo2.update(0.5, 1.0, 0.0)                    # out of order: ignored
    assert mo2.x_m == 0.0


def test_calibration_recovers_the_track_width():
    true_b = 0.61
    samples = arc_samples(0.0, 1.2, 2 * math.pi * 2 / 1.2, track=true_b)     # two full turns
    cal = calibrate_track_width(samples, 2 * 2 * math.pi)
    assert cal.track_width_m == pytest.approx(true_b, rel=1e-3)
    assert cal.centre_m < 0.01 and cal.frames == len(samples)
    with pytest.raises(ValueError, match="other way"):
        calibrate_track_width(samples, -2 * 2 * math.pi)
    with pytest.raises(ValueError, match="at least 2"):
        calibrate_track_width(samples[:1], 1.0)


def test_distance_ignores_counter_rounding_in_a_spin():
    """A spin in place with mm counters: the centre's half-mm jitter is not distance."""
    odo = WheelOdometry(B)
    left = right = 0.0
    for k in range(500):
        left -= 0.0137
        right += 0.0137
        odo.update(k * 0.02, math.floor(left * 1000) / 1000, math.floor(right * 1000) / 1000)
    assert odo.distance_m < 0.002
    odo2 = feed(WheelOdometry(B), [(k * 0.02, 0.0103 * k, 0.0103 * k) for k in range(100)]
                + [(2.0 + k * 0.02, 1.0197 - 0.0051 * k, 1.0197 - 0.0051 * k) for k in range(1, 50)])
    assert odo2.distance_m == pytest.approx(1.0197 + 0.0051 * 49, abs=3.1e-3)   # one reversal: <= 2 deadbands lost
