"""The driver against the simulated base on a `virtual` bus, lock-step in one thread: the protocol (standby, CAN
mode, the 500 ms timeout, rates, counters), a square with and without slip, calibration, resets and hooks."""
from __future__ import annotations

import itertools
import math

import can
import pytest

from drivers.scout import canlog, codec as c
from drivers.scout.bus import poll
from drivers.scout.driver import ScoutBaseDriver
from drivers.scout.config import BaseConfig
from drivers.scout.odometry import calibrate_track_width
from drivers.scout.protocol import ScoutDriverStage
from drivers.sim.scout_base import SimBaseConfig, SimulatedScoutBase
from runtime.frames import wrap_angle

DT = 0.01
CODEC = c.ScoutCodec()
_channels = itertools.count()


class LockStep:
    """Simulated base + driver stage on one virtual channel, one thread, one simulated clock."""

    def __init__(self, sim_cfg=SimBaseConfig(), base_cfg=BaseConfig(), recorder=None):
        channel = f"scout-sim-{next(_channels)}"
        self.host_bus = can.Bus(interface="virtual", channel=channel)
        self.base_bus = can.Bus(interface="virtual", channel=channel)
        self.sim = SimulatedScoutBase(self.base_bus, sim_cfg)
        self.stepper = ScoutBaseDriver(base_cfg, bus=_Tap(self.host_bus, recorder) if recorder else self.host_bus).open()
        self.stage = self.stepper.stage
        self.t = 0.0
        self.events = []

    def run(self, seconds=None, command=(0.0, 0.0), until=None, limit_s=60.0):
        end = self.t + (seconds if seconds is not None else limit_s)
        while self.t < end - 1e-9:
            self.t = round(self.t + DT, 9)
            self.sim.step(DT, self.t)
            self.stage.set_command(*command, self.t)
            self.events += self.stepper.step(self.t).events
            if until is not None and until():
                return self
        assert until is None, "condition not reached"
        return self

    def kinds(self):
        return [e.kind for e in self.events]

    def close(self):
        self.host_bus.shutdown()
        self.base_bus.shutdown()


class _Tap:
    """The host's bus, recording what it receives (rx) and sends (tx) with the simulated clock."""

    def __init__(self, bus, recorder):
        self.bus, self.recorder, self.t = bus, recorder, 0.0

    def recv(self, timeout=None):
        msg = self.bus.recv(timeout)
        if msg is not None:
            self.recorder.write(msg, stamp_s=1.7e9 + self.clock(), is_rx=True)
        return msg

    def send(self, msg):
        self.recorder.write(msg, stamp_s=1.7e9 + self.clock(), is_rx=False)
        self.bus.send(msg)


@pytest.fixture
def rig():
    rigs = []

    def make(**kw):
        r = LockStep(**kw)
        rigs.append(r)
        return r
    yield make
    for r in rigs:
        r.close()


def drive_square(r: LockStep, side_m=1.0, v=0.5, w=0.8):
    """Open-loop on the driver's own odometry, as a robot without a map would."""
    odo = r.stage.odometry
    r.run(until=lambda: r.stage.mode_confirmed)
    for _ in range(4):
        d0 = odo.distance_m
        r.run(command=(v, 0.0), until=lambda: odo.distance_m - d0 >= side_m)
        y0 = odo.yaw_total_rad
        r.run(command=(0.0, w), until=lambda: odo.yaw_total_rad - y0 >= math.pi / 2)
    r.run(1.0)                                   # stop and settle: every counter frame is in


def errors(r: LockStep):
    pose = r.stage.odometry.pose
    path = r.sim.distance_m
    pos = math.hypot(pose.x_m - r.sim.x_m, pose.y_m - r.sim.y_m)
    yaw = abs(wrap_angle(pose.yaw_rad - r.sim.yaw_rad))
    return path, pos, yaw, abs(r.stage.odometry.distance_m - path)


def test_square_without_slip_matches_truth(rig):
    r = rig()
    drive_square(r)
    path, pos, yaw, dist = errors(r)
    assert 4.0 <= path <= 4.5                   # each side overshoots by the braking distance
    assert pos <= 0.01 * path and dist <= 0.01 * path
    assert math.degrees(yaw) <= 1.0
    assert r.sim.commands_received > 500 and r.sim.timeouts == 0
    mo = r.stage.motion_odometry                 # the 0x221 cross-check agrees too, more loosely
    assert math.hypot(mo.x_m - r.sim.x_m, mo.y_m - r.sim.y_m) <= 0.03 * path


def test_square_with_slip_needs_and_gets_the_calibrated_track_width(rig, tmp_path):
    slip = SimBaseConfig(slip=0.05)
    log = tmp_path / "spin.log"
    with canlog.LogRecorder(log) as rec:         # calibration run: spin two turns of true rotation
        r = rig(sim_cfg=slip, recorder=rec)
        r.stepper._given_bus.clock = lambda: r.t
        r.run(until=lambda: r.stage.mode_confirmed)
        r.run(command=(0.0, 1.0), until=lambda: r.sim.yaw_travel_rad >= 4 * math.pi)
        r.run(1.0)
        true_yaw = r.sim.yaw_travel_rad
    samples = [(m.timestamp, *(CODEC.decode(m).signals[k] for k in ("left_odometer_m", "right_odometer_m")))
               for m in canlog.frames(canlog.read_log(log)) if m.arbitration_id == c.ODOMETRY]
    cal = calibrate_track_width(samples, true_yaw)
    assert cal.track_width_m == pytest.approx(BaseConfig().track_width_m / 0.95, rel=0.01)

    nominal = rig(sim_cfg=slip)
    drive_square(nominal)
    calibrated = rig(sim_cfg=slip, base_cfg=BaseConfig(track_width_m=cal.track_width_m))
    drive_square(calibrated)
    path, pos, yaw, dist = errors(calibrated)
    assert pos <= 0.03 * path and dist <= 0.03 * path and yaw <= 0.03 * 2 * math.pi
    _, pos_n, yaw_n, _ = errors(nominal)
    assert yaw_n > 0.03 * 2 * math.pi and yaw_n > 3 * yaw, "slip must show without calibration"


def test_standby_ignores_motion_until_can_mode():
    bus_h, bus_b = can.Bus(interface="virtual", channel="sim-standby"), can.Bus(interface="virtual",
                                                                                channel="sim-standby")
    try:
        sim = SimulatedScoutBase(bus_b)
        t = 0.0
        for _ in range(50):                      # 0x111 alone: ignored in standby
            t += DT
            bus_h.send(CODEC.motion_command(0.5, 0.0))
            sim.step(DT, t)
        assert sim.distance_m == 0.0 and sim.commands_received == 0 and sim.control_mode == c.MODE_STANDBY
        bus_h.send(CODEC.control_mode_command(c.MODE_CAN))
        for _ in range(50):
            t += DT
            bus_h.send(CODEC.motion_command(0.5, 0.0))
            sim.step(DT, t)
        assert sim.control_mode == c.MODE_CAN and sim.distance_m > 0.05
        states = [CODEC.decode(m) for _, m in poll(bus_h, t) if m.arbitration_id == c.SYSTEM_STATE]
        assert states[-1].signals["control_mode"] == c.MODE_CAN
    finally:
        bus_h.shutdown()
        bus_b.shutdown()


def test_feedback_rates_and_counters(rig):
    r = rig()
    seen = []
    bus = r.host_bus
    sim = r.sim
    t = 0.0
    for _ in range(100):                         # 1 s without a driver: just listen
        t = round(t + DT, 9)
        sim.step(DT, t)
        seen += [m for _, m in poll(bus, t)]
    by_id = {fid: [CODEC.decode(m).signals for m in seen if m.arbitration_id == fid]
             for fid in (c.SYSTEM_STATE, c.MOTION_STATE, c.ODOMETRY)}
    assert len(by_id[c.SYSTEM_STATE]) == pytest.approx(10, abs=1)
    assert len(by_id[c.MOTION_STATE]) == pytest.approx(50, abs=1)
    assert len(by_id[c.ODOMETRY]) == pytest.approx(50, abs=1)
    counts = [s["count"] for s in by_id[c.SYSTEM_STATE]]
    assert all((b - a) % 256 == 1 for a, b in zip(counts, counts[1:]))
    first = by_id[c.ODOMETRY][0]
    assert first["left_odometer_m"] != 0 and first["right_odometer_m"] != 0    # counters run from power-on


def test_command_timeout_stops_the_base(rig):
    r = rig(base_cfg=BaseConfig())
    r.run(until=lambda: r.stage.mode_confirmed)
    r.run(2.0, command=(0.5, 0.0))
    moving_at = r.sim.x_m
    # the host goes silent (no more 0x111): step only the simulator
    for _ in range(100):
        r.t = round(r.t + DT, 9)
        r.sim.step(DT, r.t)
    stopped_x = r.sim.x_m
    for _ in range(50):
        r.t = round(r.t + DT, 9)
        r.sim.step(DT, r.t)
    assert r.sim.timeouts == 1 and r.sim.velocity == (0.0, 0.0)
    assert r.sim.x_m == stopped_x > moving_at
    assert stopped_x - moving_at < 0.5 * 0.55 + 0.1     # ran on for ~0.5 s, then braked


def test_rc_takeover_and_power_cycle_are_survived(rig):
    r = rig()
    r.run(until=lambda: r.stage.mode_confirmed)
    r.run(1.0, command=(0.5, 0.0))
    r.sim.rc_active = True
    r.run(1.0, command=(0.5, 0.0))
    assert "rc_takeover" in r.kinds()
    x_rc = r.sim.x_m
    r.run(0.5, command=(0.5, 0.0))
    assert r.sim.x_m == x_rc, "RC has authority: host commands are ignored"
    r.sim.rc_active = False
    r.run(until=lambda: r.stage.mode_confirmed, command=(0.5, 0.0))
    assert "rc_released" in r.kinds()
    r.run(1.0, command=(0.5, 0.0))
    before = r.stage.odometry.pose
    r.sim.power_cycle()                          # counters to zero, standby
    r.run(until=lambda: r.stage.mode_confirmed)
    r.run(1.0, command=(0.3, 0.0))
    r.run(1.0)
    assert "odometer_reset" in r.kinds() and "mode_lost" in r.kinds()
    moved_after = r.stage.odometry.x_m - before.x_m
    assert r.stage.odometry.resets == 1 and 0.2 < moved_after < 0.45
    # the pose held across the reset: odometry still agrees with the truth
    assert r.stage.odometry.x_m == pytest.approx(r.sim.x_m, abs=0.03)


def test_stop_and_blocked_hooks(rig):
    r = rig()
    r.run(until=lambda: r.stage.mode_confirmed)
    r.run(1.5, command=(0.5, 0.0))
    assert r.sim.velocity[0] > 0.4
    r.sim.stop()
    assert r.sim.velocity == (0.0, 0.0)
    r.sim.blocked = True
    x, odo = r.sim.x_m, r.stage.odometry.distance_m
    r.run(1.0, command=(0.5, 0.0))
    assert r.sim.x_m == x and r.stage.odometry.distance_m == pytest.approx(odo, abs=1e-3)
    r.sim.blocked = False
    r.run(1.0, command=(0.5, 0.0))
    assert r.sim.x_m > x + 0.1
