"""LidarClock: sensor time-of-hour -> host time, rollover, drift, jumps; fed like the live path feeds it."""
from __future__ import annotations

import numpy as np
import pytest

from drivers.vlp16.lidar_clock import LidarClock, LidarClockConfig

PERIOD_US = 1327


def stream(n: int, toh0_us: int, host0_s: float, latency_s, rate_error_ppm: float = 0.0):
    """(receive time, toh) of ``n`` packets; ``latency_s`` is an array of per-packet network+kernel delays."""
    toh = (toh0_us + np.arange(n) * PERIOD_US) % 3_600_000_000
    sensor_elapsed = np.arange(n) * PERIOD_US * 1e-6
    host = host0_s + sensor_elapsed * (1 + rate_error_ppm * 1e-6) + latency_s
    return host, toh


def test_offset_is_the_least_delayed_packet():
    rng = np.random.default_rng(1)
    latency = 0.0002 + rng.exponential(0.0005, 2000)
    latency[700] = 0.00005                                  # the quickest packet bounds the offset
    host, toh = stream(2000, 1_234_567_890, 50.0, latency)
    clock = LidarClock()
    out = np.array([clock.update(h, int(t)) for h, t in zip(host, toh)])
    err = out - (host - latency)               # how much later than the true stamp time the estimate is
    # the estimate's error is the least delay seen, each aged by the drift leak: min_k(latency_k + leak * age)
    leak = LidarClockConfig().drift_ppm * 1e-6
    bound = leak * host + np.minimum.accumulate(latency - leak * host)
    assert np.allclose(err, bound, atol=1e-9) and (err >= 0).all()
    assert err[701] == pytest.approx(0.00005, abs=1e-6) and err.max() <= latency[0]
    assert clock.jumps == 0 and clock.take_events() == []


def test_hour_rollover_is_continuous():
    host, toh = stream(3000, 3_600_000_000 - 1_000_000, 10.0, np.full(3000, 0.001))  # rolls over after ~1 s
    clock = LidarClock()
    out = np.array([clock.update(h, int(t)) for h, t in zip(host, toh)])
    assert toh[-1] < toh[0] and clock.rollovers == 1
    assert np.allclose(np.diff(out), PERIOD_US * 1e-6, atol=1e-9)
    # a packet from just before the rollover arriving late lands in the previous hour
    assert clock.to_host(3_600_000_000 - 10) == pytest.approx(out[0] + 999_990e-6, abs=1e-6)


def test_follows_a_slow_sensor_clock_within_the_drift_budget():
    host, toh = stream(20_000, 0, 0.0, np.full(20_000, 0.0003), rate_error_ppm=100)   # host runs 100 ppm fast
    clock = LidarClock(LidarClockConfig(drift_ppm=200))
    out = np.array([clock.update(h, int(t)) for h, t in zip(host, toh)])
    err = out - (host - 0.0003)
    assert np.abs(err).max() < 0.0003 + 30e-6      # 26.5 s at 100 ppm would be 2.6 ms off without the leak


def test_backward_jump_needs_confirmation_and_is_reported():
    cfg = LidarClockConfig(jump_threshold_s=0.5, confirm_s=0.2)
    clock = LidarClock(cfg)
    host, toh = stream(400, 1_000_000_000, 100.0, np.full(400, 0.0005))
    for h, t in zip(host[:200], toh[:200]):
        clock.update(h, int(t))
    # a host stall: 50 packets arrive 0.8 s late, then it recovers (no jump)
    for h, t in zip(host[200:250] + 0.8, toh[200:250]):
        clock.update(h, int(t))
    for h, t in zip(host[250:], toh[250:]):
        clock.update(h, int(t))
    assert clock.jumps == 0
    # the sensor clock steps back 10 s and stays there: a jump once confirmed, with an event
    host2, toh2 = stream(400, int(toh[-1]) - 10_000_000, host[-1] + 0.0013, np.full(400, 0.0005))
    out = [clock.update(h, int(t)) for h, t in zip(host2, toh2)]
    (event,) = clock.take_events()
    assert clock.jumps == 1 and event.kind == "clock_jump" and "backward" in event.detail
    assert event.stamp_s == pytest.approx(host2[0] + 0.2, abs=0.002)
    # re-estimated: with a steady 0.5 ms delay the estimate is the receive time (the delay itself is unknowable)
    assert out[-1] == pytest.approx(host2[-1], abs=1e-9)


def test_forward_jump_is_immediate():
    clock = LidarClock()
    host, toh = stream(100, 2_000_000_000, 5.0, np.full(100, 0.0004))
    for h, t in zip(host, toh):
        clock.update(h, int(t))
    t_after = clock.update(host[-1] + 0.0013, int(toh[-1]) + 5_000_000)     # GPS lock moves the sensor ahead 5 s
    assert clock.jumps == 1 and t_after == pytest.approx(host[-1] + 0.0013, abs=1e-9)
    assert "forward" in clock.take_events()[0].detail


def test_config_is_validated():
    with pytest.raises(ValueError):
        LidarClockConfig(jump_threshold_s=0)
