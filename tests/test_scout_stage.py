"""The driver stage alone (frames in, frames out, no bus): mode entry, the 50 Hz command, the command gate,
freshness, RC takeover, faults, V1, shutdown and reopen."""
from __future__ import annotations

import math

import can
import pytest

from drivers.scout import codec as c
from drivers.scout.config import BaseConfig
from drivers.scout.protocol import ScoutDriverStage
from runtime.messages import BaseStatus, MotionState, OdometerReading, Pose2D
from runtime.robot import RobotGeometry

CODEC = c.ScoutCodec()
DT = 0.01


def system_state(mode=c.MODE_CAN, state=0, fault=0, volts=25.0):
    return CODEC.encode(c.SYSTEM_STATE, {"vehicle_state": state, "control_mode": mode, "battery_voltage_v": volts,
                                         "fault_code": fault})


def motion_state(v=0.0, w=0.0):
    return CODEC.encode(c.MOTION_STATE, {"linear_velocity_mps": v, "angular_velocity_radps": w})


def odometry(left, right):
    return CODEC.encode(c.ODOMETRY, {"left_odometer_m": left, "right_odometer_m": right})


class Harness:
    """A stage fed with healthy feedback every tick (a perfect, instant base) unless told otherwise."""

    def __init__(self, config=BaseConfig(), mode=c.MODE_CAN, **kw):
        self.stage = ScoutDriverStage(config, RobotGeometry(**kw))
        self.t = 0.0
        self.mode = mode
        self.state = 0
        self.fault = 0
        self.feedback = True
        self.sent: list[tuple[float, can.Message]] = []
        self.events = []
        self.messages = []

    def run(self, seconds, command=None):
        for _ in range(round(seconds / DT)):
            self.t = round(self.t + DT, 9)
            rx = []
            if self.feedback:
                rx = [(self.t, motion_state()), (self.t, odometry(1.0, 2.0))]
                if round(self.t / DT) % 10 == 0:
                    rx.append((self.t, system_state(self.mode, self.state, self.fault)))
            if command is not None:
                self.stage.set_command(*command, self.t)
            out = self.stage.step(rx, self.t)
            self.sent += [(self.t, f) for f in out.frames]
            self.events += out.events
            self.messages += out.messages
        return self

    def motion(self, since=-1.0):
        return [(t, CODEC.decode(f).signals) for t, f in self.sent if f.arbitration_id == c.MOTION_COMMAND
                and t > since]

    def kinds(self):
        return [e.kind for e in self.events]


def test_enters_can_mode_and_retries_until_confirmed():
    h = Harness(mode=c.MODE_STANDBY).run(1.0, command=(0.5, 0.0))
    modes = [t for t, f in h.sent if f.arbitration_id == c.CONTROL_MODE_COMMAND]
    assert modes[0] == pytest.approx(DT) and len(modes) == pytest.approx(1.0 / 0.2, abs=1)
    assert all(CODEC.decode(f).signals["control_mode"] == 1 for _, f in h.sent if f.arbitration_id == 0x421)
    assert all(s["linear_velocity_mps"] == 0 for _, s in h.motion()), "no motion before CAN mode is confirmed"
    h.mode = c.MODE_CAN
    h.run(1.0, command=(0.5, 0.0))
    assert "can_mode" in h.kinds()
    late_modes = [t for t, f in h.sent if f.arbitration_id == c.CONTROL_MODE_COMMAND and t > 1.2]
    assert late_modes == [], "0x421 stops once the base confirms"
    assert h.motion()[-1][1]["linear_velocity_mps"] == pytest.approx(0.5)


def test_mode_entry_timeout_is_an_event():
    h = Harness(BaseConfig(mode_entry_timeout_s=0.5), mode=c.MODE_STANDBY).run(1.0)
    assert h.kinds().count("mode_entry_timeout") == 1


def test_command_rate_is_50_hz():
    h = Harness().run(2.0, command=(0.2, 0.0))
    times = [t for t, _ in h.motion()]
    assert len(times) == pytest.approx(100, abs=1)
    gaps = {round(b - a, 6) for a, b in zip(times, times[1:])}
    assert gaps == {0.02}


def test_clamped_and_acceleration_limited():
    geo = dict(max_v_mps=1.0, max_accel_mps2=1.0, max_omega_radps=1.5, max_alpha_radps2=3.0)
    h = Harness(**geo).run(0.3).run(3.0, command=(5.0, -9.0))
    cmds = h.motion(since=0.3)
    v = [s["linear_velocity_mps"] for _, s in cmds]
    w = [s["angular_velocity_radps"] for _, s in cmds]
    assert max(v) == pytest.approx(1.0) and min(w) == pytest.approx(-1.5)
    dv = [b - a for a, b in zip(v, v[1:])]
    assert max(dv) <= 1.0 * 0.02 + 1e-3 and min(dv) >= -1e-9      # 1 mm/s resolution on the wire
    assert v[0] <= 0.021
    assert h.stage.stats.commands_clamped > 0
    h.run(0.5, command=(-2.0, 0.0))
    assert min(s["linear_velocity_mps"] for _, s in h.motion(since=3.3)) >= -0.3 - 1e-9   # reverse limit


def test_explicit_stop_bypasses_the_limit_and_goes_out_at_once():
    h = Harness().run(0.3).run(2.0, command=(1.0, 0.0))
    assert h.motion()[-1][1]["linear_velocity_mps"] == pytest.approx(1.0)
    t_last = h.motion()[-1][0]
    h.t = round(h.t + 0.005, 9)                  # between two command slots
    h.stage.stop(h.t)
    out = h.stage.tick(h.t)
    assert h.t - t_last < 0.02
    assert [CODEC.decode(f).signals["linear_velocity_mps"] for f in out.frames] == [0.0]


def test_non_finite_command_is_refused():
    h = Harness().run(0.3).run(1.0, command=(0.5, 0.0))
    events = h.stage.set_command(math.nan, 0.0, h.t)
    assert [e.kind for e in events] == ["command_refused"] and h.stage.stats.commands_refused == 1
    h.run(1.0)
    assert h.motion()[-1][1]["linear_velocity_mps"] == 0.0
    h.stage.set_command(0.1, math.inf, h.t)
    assert h.stage.stats.commands_refused == 2


def test_stale_command_ramps_to_zero():
    h = Harness().run(0.3).run(1.0, command=(0.6, 0.0))
    h.run(1.5)                                   # the app stopped commanding
    assert h.kinds().count("command_stale") == 1
    v = [s["linear_velocity_mps"] for t, s in h.motion(since=1.3)]
    assert v[-1] == 0.0
    assert v[:20] == sorted(v[:20], reverse=True) and v[0] > 0.3   # held, then ramped (2 m/s^2), not dropped


def test_stale_feedback_event_zero_and_recovery():
    h = Harness().run(0.3).run(1.0, command=(0.5, 0.0))
    h.feedback = False
    h.run(0.6, command=(0.5, 0.0))
    stale = [e.detail for e in h.events if e.kind == "stale_feedback"]
    assert any("0x221" in d for d in stale) and any("0x311" in d for d in stale) and any("0x211" in d for d in stale)
    assert h.motion()[-1][1]["linear_velocity_mps"] == 0.0
    h.feedback = True
    h.run(0.5, command=(0.5, 0.0))
    assert h.kinds().count("feedback_restored") == 3
    assert h.motion()[-1][1]["linear_velocity_mps"] > 0.0


def test_rc_takeover_holds_zero_and_hands_back():
    h = Harness().run(0.3).run(1.0, command=(0.5, 0.0))
    h.mode = c.MODE_RC
    h.run(1.0, command=(0.5, 0.0))
    assert "rc_takeover" in h.kinds()
    assert h.motion()[-1][1]["linear_velocity_mps"] == 0.0
    assert not [f for t, f in h.sent if f.arbitration_id == c.CONTROL_MODE_COMMAND and t > 1.5]
    h.mode = c.MODE_STANDBY                      # operator switched the RC off: the base is in standby
    h.run(0.3, command=(0.5, 0.0))
    assert "rc_released" in h.kinds()
    assert [f for t, f in h.sent if f.arbitration_id == c.CONTROL_MODE_COMMAND and t > 2.3]


def test_faults_and_estop_are_events():
    h = Harness().run(0.3).run(0.5, command=(0.5, 0.0))
    h.fault = 0x0004
    h.state = c.VEHICLE_ESTOP
    h.run(0.3, command=(0.5, 0.0))
    kinds = h.kinds()
    assert "estop" in kinds and "fault" in kinds
    assert "rc_signal_loss" in next(e.detail for e in h.events if e.kind == "fault")
    assert h.motion()[-1][1]["linear_velocity_mps"] == 0.0
    h.fault, h.state = 0, 0
    h.run(0.3, command=(0.5, 0.0))
    assert "fault_cleared" in h.kinds() and "vehicle_normal" in h.kinds()


def test_v1_base_is_an_event_and_never_driven():
    h = Harness().run(0.3)
    out = h.stage.receive([(h.t, can.Message(arbitration_id=0x151, data=bytes(8), is_extended_id=False))])
    assert [e.kind for e in out.events] == ["protocol_v1"] and "not supported" in out.events[0].detail
    h.run(0.5, command=(0.5, 0.0))
    assert h.motion()[-1][1]["linear_velocity_mps"] == 0.0


def test_typed_messages_and_pose():
    h = Harness().run(0.3)
    kinds = {type(m) for m in h.messages}
    assert {BaseStatus, MotionState, OdometerReading, Pose2D} <= kinds
    status = next(m for m in h.messages if isinstance(m, BaseStatus))
    assert status.control_mode == 1 and status.battery_voltage_v == pytest.approx(25.0)


def test_malformed_and_own_frames_are_counted_not_raised():
    st = ScoutDriverStage()
    out = st.receive([(0.0, can.Message(arbitration_id=0x221, data=b"\x01", is_extended_id=False)),
                      (0.0, can.Message(arbitration_id=0x221, data=b"\x01", is_extended_id=False)),
                      (0.0, can.Message(arbitration_id=0x7AA, data=bytes(8), is_extended_id=False)),
                      (0.0, CODEC.motion_command(0.1, 0.0))])
    assert st.stats.rx_rejected == {"wrong_dlc": 2, "unknown_id": 1} and st.stats.rx_host_frames == 1
    assert [e.kind for e in out.events] == ["rx_rejected", "rx_rejected"]   # the first of each reason


def test_shutdown_sends_zero_and_stays_stopped():
    h = Harness().run(0.3).run(1.0, command=(0.5, 0.0))
    frames = h.stage.shutdown(h.t)
    assert [CODEC.decode(f).signals["linear_velocity_mps"] for f in frames] == [0.0]
    h.run(0.5, command=(0.5, 0.0))
    assert all(s["linear_velocity_mps"] == 0.0 for _, s in h.motion(since=1.3))


def test_reopen_re_enters_can_mode():
    h = Harness().run(0.5, command=(0.3, 0.0))
    assert h.stage.mode_confirmed
    n_modes = sum(f.arbitration_id == c.CONTROL_MODE_COMMAND for _, f in h.sent)
    h.stage.bus_error(h.t, "test")
    h.stage.bus_reopened(h.t)
    assert not h.stage.mode_confirmed
    h.run(0.05, command=(0.3, 0.0))
    assert sum(f.arbitration_id == c.CONTROL_MODE_COMMAND for _, f in h.sent) == n_modes + 1
    assert h.stage.stats.bus_errors == 1
