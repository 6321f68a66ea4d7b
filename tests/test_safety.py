"""Safety: the supervisor's transitions, input health, the gate's holds and its stop zone, the [safety] config."""
from __future__ import annotations

import dataclasses
import math
import time

import numpy as np
import pytest

from runtime.config import ConfigError, from_dict
from runtime.messages import BaseStatus, BmsState, Event, PlanarScan, Severity, VelocityCommand
from runtime.robot import RobotGeometry
from runtime.safety import (InputHealth, SafetyConfig, SafetyGate, State, StopZoneConfig, Supervisor, cloud_points,
                            scan_points)
from runtime.settings import Settings, load_settings, settings_from_dict
from tests.conftest import REPO

ROBOT = RobotGeometry()
A, B = 0.5 * ROBOT.length_m, 0.5 * ROBOT.width_m     # 0.306, 0.29
CFG = SafetyConfig()


def scout(kind: str, t: float, detail: str = "") -> Event:
    return Event(t, "scout", kind, detail)


def kinds(events: list[Event]) -> list[str]:
    return [e.kind for e in events]


def states(events: list[Event]) -> list[str]:
    return [e.detail for e in events if e.kind == "state"]


def supervisor(**kw) -> Supervisor:
    return Supervisor(dataclasses.replace(CFG, **kw))


def in_can_mode(sup: Supervisor, t: float = 0.0) -> Supervisor:
    sup.on_event(scout("can_mode", t, "CAN command mode confirmed"))
    return sup


def exploring(**kw) -> Supervisor:
    sup = in_can_mode(supervisor(**kw))
    sup.ready(1.0)
    assert sup.operator("start", 2.0)
    assert sup.state is State.EXPLORING
    sup.take_events()
    return sup


# ---------------------------------------------------------------------------------------------------- supervisor
def test_starts_in_starting_without_motion():
    sup = Supervisor(CFG)
    assert sup.state is State.STARTING and not sup.motion_allowed and not sup.ended and not sup.returning


def test_ready_arms_and_waits_for_an_operator_start_without_autostart():
    sup = in_can_mode(supervisor(autostart=False))
    sup.ready(1.0)
    assert sup.state is State.ARMED and not sup.motion_allowed
    assert states(sup.take_events()) == ["starting -> armed: warm-up done"]
    assert sup.operator("start", 2.0)
    assert sup.state is State.EXPLORING and sup.motion_allowed
    ev = sup.take_events()
    assert ev[0].source == "safety" and ev[0].stamp_s == 2.0
    assert states(ev) == ["armed -> exploring: operator start"]


def test_autostart_goes_straight_to_exploring():
    sup = in_can_mode(supervisor(autostart=True))
    sup.ready(1.0)
    assert sup.state is State.EXPLORING
    assert states(sup.take_events()) == ["starting -> armed: warm-up done", "armed -> exploring: autostart"]


def test_autostart_waits_for_can_mode_then_goes():
    sup = supervisor(autostart=True)
    sup.ready(1.0)
    assert sup.state is State.ARMED
    assert "autostart_waiting" in kinds(sup.take_events())
    sup.on_event(scout("can_mode", 1.5))
    assert sup.state is State.EXPLORING


def test_autostart_is_cancelled_by_rc_or_estop_before_it_fires():
    for kind in ("rc_takeover", "estop"):
        sup = supervisor(autostart=True)
        sup.on_event(scout(kind, 0.5))
        sup.ready(1.0)
        sup.on_event(scout("rc_released" if kind == "rc_takeover" else "vehicle_normal", 2.0))
        sup.on_event(scout("can_mode", 2.1))
        assert sup.state is State.ARMED, kind        # the operator touched it: a start is required
        assert "autostart_cancelled" in kinds(sup.take_events())
        assert sup.operator("start", 3.0) and sup.state is State.EXPLORING


def test_operator_pause_cancels_a_pending_autostart():
    sup = supervisor(autostart=True)
    sup.ready(1.0)
    sup.operator("pause", 1.2)
    sup.on_event(scout("can_mode", 1.5))
    assert sup.state is State.ARMED


def test_start_before_ready_is_ignored_with_an_info_event():
    sup = in_can_mode(supervisor())
    assert not sup.operator("start", 0.5)
    assert sup.state is State.STARTING
    ev = sup.take_events()
    assert kinds(ev) == ["ignored"] and ev[0].severity is Severity.INFO


def test_start_is_refused_outside_can_mode():
    sup = supervisor()
    sup.ready(1.0)
    assert not sup.operator("start", 2.0)
    assert sup.state is State.ARMED
    ev = [e for e in sup.take_events() if e.kind == "refused"]
    assert len(ev) == 1 and "not in CAN mode" in ev[0].detail


def test_pause_resume_from_exploring_and_from_returning():
    sup = exploring()
    assert sup.operator("pause", 3.0) and sup.state is State.PAUSED and not sup.motion_allowed
    assert sup.operator("resume", 4.0) and sup.state is State.EXPLORING
    sup.exploration_done(5.0, "coverage")
    assert sup.state is State.RETURNING and sup.returning and sup.motion_allowed
    assert sup.operator("pause", 6.0) and sup.state is State.PAUSED
    assert sup.resume_to is State.RETURNING
    assert sup.operator("resume", 7.0) and sup.state is State.RETURNING
    assert states(sup.take_events()) == [
        "exploring -> paused: operator pause", "paused -> exploring: operator resume",
        "exploring -> returning: exploration done (coverage)", "returning -> paused: operator pause",
        "paused -> returning: operator resume"]


def test_operator_start_in_paused_resumes_too():
    sup = exploring()
    sup.operator("pause", 3.0)
    assert sup.operator("start", 4.0) and sup.state is State.EXPLORING


@pytest.mark.parametrize("first", ["starting", "armed", "exploring", "paused", "returning"])
def test_stop_ends_every_live_state(first):
    sup = exploring()
    if first == "starting":
        sup = supervisor()
    elif first == "armed":
        sup = in_can_mode(supervisor())
        sup.ready(1.0)
    elif first == "paused":
        sup.operator("pause", 3.0)
    elif first == "returning":
        sup.exploration_done(3.0)
    assert sup.state.value == first
    assert sup.operator("stop", 10.0)
    assert sup.state is State.DONE and sup.ended and not sup.motion_allowed


def test_illegal_transitions_are_ignored_with_info_events():
    sup = exploring()
    assert not sup.operator("resume", 3.0)          # not paused
    sup.returned(3.1)                                # not returning
    sup.ready(3.2)                                   # not starting
    assert sup.state is State.EXPLORING
    ev = sup.take_events()
    assert kinds(ev) == ["ignored"] * 3 and all(e.severity is Severity.INFO for e in ev)
    assert not sup.operator("dance", 4.0)
    assert kinds(sup.take_events()) == ["refused"] and sup.state is State.EXPLORING
    sup.operator("stop", 5.0)
    assert not sup.operator("start", 6.0) and sup.state is State.DONE


def test_rc_takeover_pauses_release_does_not_resume_and_resume_needs_can_mode():
    sup = exploring()
    sup.on_event(scout("rc_takeover", 3.0, "remote control has taken over; holding zero"))
    assert sup.state is State.PAUSED and not sup.motion_allowed
    assert "rc_takeover" in sup.reason
    assert not sup.operator("resume", 3.5)          # RC still has it
    sup.on_event(scout("rc_released", 4.0, "remote control released; base in standby mode"))
    assert sup.state is State.PAUSED                # released alone does not resume
    assert not sup.operator("resume", 4.5)          # standby, not CAN
    refused = [e.detail for e in sup.take_events() if e.kind == "refused"]
    assert len(refused) == 2 and "remote control" in refused[0] and "not in CAN mode" in refused[1]
    sup.on_event(scout("can_mode", 5.0))
    assert sup.state is State.PAUSED                # CAN mode alone does not resume either
    assert sup.operator("resume", 6.0) and sup.state is State.EXPLORING


@pytest.mark.parametrize("kind", ["estop", "base_exception"])
def test_estop_pauses_and_resume_is_refused_until_vehicle_normal(kind):
    sup = exploring()
    sup.exploration_done(2.5)
    sup.on_event(scout(kind, 3.0, "vehicle state 1"))
    assert sup.state is State.PAUSED and sup.resume_to is State.RETURNING
    sup.on_event(scout("vehicle_normal", 4.0))
    assert sup.state is State.PAUSED
    sup2 = exploring()
    sup2.on_event(scout(kind, 3.0))
    assert not sup2.operator("resume", 3.5)
    assert any(e.kind == "refused" and ("E-stop" in e.detail or "exception" in e.detail) for e in sup2.take_events())
    assert sup.operator("resume", 5.0) and sup.state is State.RETURNING


def test_a_base_fault_refuses_resume_until_cleared_unless_configured_off():
    sup = exploring()
    sup.on_event(scout("fault", 3.0, "fault word 0x0100 (battery_fault)"))
    assert sup.state is State.EXPLORING             # a fault word alone does not pause
    sup.operator("pause", 3.5)
    assert not sup.operator("resume", 4.0)
    assert any("battery_fault" in e.detail for e in sup.take_events() if e.kind == "refused")
    sup.on_event(scout("fault_cleared", 4.5))
    assert sup.operator("resume", 5.0)
    lax = exploring(fault_blocks_resume=False)
    lax.on_event(scout("fault", 3.0, "fault word 0x0400 (rc_signal_loss)"))
    lax.operator("pause", 3.5)
    assert lax.operator("resume", 4.0)


def test_bus_reopen_forgets_can_mode_and_other_sources_are_not_the_base():
    sup = exploring()
    sup.on_event(scout("bus_reopened", 3.0))
    sup.operator("pause", 3.1)
    assert not sup.operator("resume", 3.2)
    sup.on_event(Event(3.3, "vlp16", "estop", ""))  # not the base's
    sup.on_event(scout("can_mode", 3.4))
    assert sup.operator("resume", 3.5) and sup.state is State.EXPLORING


def status(t: float, volts: float) -> BaseStatus:
    return BaseStatus(t, 0, 1, volts, 0)


def bms(t: float, soc: float) -> BmsState:
    return BmsState(t, soc, 100.0, 24.0, 1.0, 25.0)


def test_battery_below_return_briefly_does_nothing():
    sup = exploring()
    for i in range(40):                             # 4 s below, then a normal reading resets it
        sup.on_battery(status(10.0 + 0.1 * i, 22.9), 10.0 + 0.1 * i)
    sup.on_battery(status(14.0, 24.5), 14.0)
    for i in range(40):
        sup.on_battery(status(14.1 + 0.1 * i, 22.9), 14.1 + 0.1 * i)
    assert sup.state is State.EXPLORING and sup.battery_level == "ok"
    assert not [e for e in sup.take_events() if e.kind.startswith("battery")]


def test_battery_below_return_sustained_returns_then_below_stop_stops():
    sup = exploring()
    for i in range(51):
        sup.on_battery(status(10.0 + 0.1 * i, 22.9), 10.0 + 0.1 * i)
    assert sup.state is State.RETURNING
    ev = sup.take_events()
    assert kinds(ev) == ["battery_low", "state"] and "22.9 V below 23.0 V" in ev[0].detail
    for i in range(51):
        sup.on_battery(status(20.0 + 0.1 * i, 21.8), 20.0 + 0.1 * i)
    assert sup.state is State.DONE
    ev = sup.take_events()
    assert kinds(ev) == ["battery_critical", "state"] and ev[0].severity is Severity.ERROR


def test_battery_soc_from_the_bms_counts_too_and_zero_readings_do_not():
    sup = exploring()
    for i in range(60):
        sup.on_battery(bms(10.0 + 0.1 * i, 0.0), 10.0 + 0.1 * i)          # no reading (unverified scales)
    assert sup.state is State.EXPLORING
    for i in range(60):
        sup.on_battery(bms(20.0 + 0.1 * i, 8.0), 20.0 + 0.1 * i)
    assert sup.state is State.DONE                   # below the stop soc: stop, not return


def test_battery_low_without_return_to_start_stops_and_low_battery_refuses_a_first_start():
    sup = exploring(return_to_start=False)
    for i in range(51):
        sup.on_battery(status(10.0 + 0.1 * i, 22.9), 10.0 + 0.1 * i)
    assert sup.state is State.DONE
    armed = in_can_mode(supervisor())
    armed.ready(1.0)
    for i in range(51):
        armed.on_battery(status(2.0 + 0.1 * i, 22.9), 2.0 + 0.1 * i)
    assert armed.state is State.ARMED
    assert not armed.operator("start", 8.0)
    assert any(e.kind == "refused" and "battery" in e.detail for e in armed.take_events())


def test_battery_low_while_paused_resumes_into_returning():
    sup = exploring()
    sup.operator("pause", 3.0)
    for i in range(51):
        sup.on_battery(status(10.0 + 0.1 * i, 22.9), 10.0 + 0.1 * i)
    assert sup.state is State.PAUSED and sup.resume_to is State.RETURNING
    assert sup.operator("resume", 20.0) and sup.state is State.RETURNING


def test_exploration_done_returns_then_returned_is_done():
    sup = exploring()
    sup.exploration_done(10.0, "coverage")
    assert sup.state is State.RETURNING and sup.returning
    sup.returned(20.0)
    assert sup.state is State.DONE and sup.ended and not sup.returning
    assert states(sup.take_events())[-1] == "returning -> done: back at the start"


def test_exploration_done_without_return_to_start_is_done():
    sup = exploring(return_to_start=False)
    sup.exploration_done(10.0)
    assert sup.state is State.DONE


def test_fault_is_terminal():
    sup = exploring()
    sup.fault(3.0, "hung loop")
    assert sup.state is State.FAULTED and sup.ended and not sup.motion_allowed
    ev = sup.take_events()
    assert ev[-1].severity is Severity.ERROR and "hung loop" in ev[-1].detail
    for act in (lambda: sup.operator("resume", 4.0), lambda: sup.operator("start", 4.0),
                lambda: sup.operator("stop", 4.0), lambda: sup.ready(4.0), lambda: sup.returned(4.0),
                lambda: sup.exploration_done(4.0), lambda: sup.fault(4.0, "again"),
                lambda: sup.on_event(scout("can_mode", 4.0))):
        act()
        assert sup.state is State.FAULTED
    for i in range(60):
        sup.on_battery(status(5.0 + 0.1 * i, 21.0), 5.0 + 0.1 * i)
    assert sup.state is State.FAULTED
    # a fault also reaches faulted from starting and from done
    for sup in (supervisor(), exploring()):
        if sup.state is State.EXPLORING:
            sup.operator("stop", 1.0)
        sup.fault(2.0, "x")
        assert sup.state is State.FAULTED


# ---------------------------------------------------------------------------------------------------- input health
def test_input_health_ages_validity_and_stale_lists():
    h = InputHealth.from_config(CFG)
    assert h.names == ("revolutions", "odometry", "base_feedback", "map")
    assert h.age_s("odometry", 0.0) == math.inf and not h.valid("odometry", 0.0)
    assert h.stale(0.0) == ["revolutions", "odometry", "base_feedback", "map"]
    for name in h.names:
        h.mark(name, 1.0)
    assert h.stale(1.05) == [] and h.all_valid(1.05)
    assert h.age_s("revolutions", 1.05) == pytest.approx(0.05)
    assert h.stale(1.12) == ["odometry", "base_feedback"]          # 0.1 s timeouts
    assert h.stale(1.2) == ["revolutions", "odometry", "base_feedback"]
    assert h.stale(2.5) == ["revolutions", "odometry", "base_feedback", "map"]
    h.mark("odometry", 2.45)
    h.mark("odometry", 2.0)                                        # older: does not age it
    assert h.valid("odometry", 2.5) and h.age_s("odometry", 2.5) == pytest.approx(0.05)
    t = h.table(2.5)
    assert t["odometry"] == {"age_s": 0.05, "timeout_s": 0.1, "valid": True, "count": 3}
    assert t["map"]["valid"] is False and t["map"]["count"] == 1
    assert InputHealth({"x": 1.0}).table(0.0)["x"]["age_s"] is None   # never seen: None, not inf (JSON)
    with pytest.raises(KeyError):
        h.mark("nonsense", 1.0)
    with pytest.raises(ValueError):
        InputHealth({"x": 0.0})


# ---------------------------------------------------------------------------------------------------- the gate
def healthy(now: float) -> InputHealth:
    h = InputHealth.from_config(CFG)
    for name in h.names:
        h.mark(name, now)
    return h


def wall(x: float, n: int = 50, z: float = 0.3, y_half: float = 0.25) -> np.ndarray:
    ys = np.linspace(-y_half, y_half, n)
    return np.column_stack((np.full(n, x), ys, np.full(n, z)))


def gate_at(points: np.ndarray | None = None, now: float = 10.0, **zone) -> SafetyGate:
    cfg = dataclasses.replace(CFG, stop_zone=dataclasses.replace(CFG.stop_zone, **zone)) if zone else CFG
    g = SafetyGate(cfg, ROBOT)
    g.update_points(np.empty((0, 3)) if points is None else points, now)
    return g


def test_gate_passes_when_all_is_well():
    g, sup = gate_at(), exploring()
    cmd = VelocityCommand(10.0, 0.5, 0.2)
    assert g.hold_reason(10.0, healthy(10.0), sup, 0.5) is None
    assert g.filter(cmd, 10.0, healthy(10.0), sup) is cmd
    assert g.take_events() == [] and not g.held


def test_gate_each_hold_reason():
    now, sup = 10.0, exploring()
    g = gate_at()
    for name, want in (("revolutions", "lidar stale 0.21 s"), ("odometry", "odometry stale 0.21 s"),
                       ("base_feedback", "base feedback stale 0.21 s")):
        h2 = InputHealth.from_config(CFG)
        for other in h2.names:
            h2.mark(other, now - 0.21 if other == name else now)
        assert g.hold_reason(now, h2, sup, 0.5) == want
    h = InputHealth.from_config(CFG)
    for other in h.names:
        h.mark(other, now - 1.5 if other == "map" else now)
    assert g.hold_reason(now, h, sup, 0.5) == "map stale 1.50 s"
    assert g.hold_reason(now, InputHealth.from_config(CFG), sup, 0.5) == "lidar never seen"
    for _ in range(CFG.max_control_failures - 1):
        g.note_control(False)
    assert g.hold_reason(now, healthy(now), sup, 0.5) is None
    g.note_control(False)
    assert g.hold_reason(now, healthy(now), sup, 0.5) == "20 control failures in a row"
    g.note_control(True)
    assert g.hold_reason(now, healthy(now), sup, 0.5) is None
    g2 = gate_at(wall(A + 0.04))
    assert g2.hold_reason(now, healthy(now), sup, 0.3) == "stop zone: 50 points 0.04 m ahead"
    sup.operator("pause", now)
    assert g.hold_reason(now, healthy(now), sup, 0.5) == "supervisor paused"
    g.shutdown(now)
    assert g.hold_reason(now, healthy(now), sup, 0.5) == "shutdown"
    sup.operator("resume", now)
    assert g.hold_reason(now + 1, healthy(now + 1), sup, 0.0) == "shutdown"      # forever
    assert gate_at().hold_reason(now, healthy(now), exploring(), math.nan).startswith("non-finite command")


def test_gate_holds_on_every_non_motion_state():
    g, now = gate_at(), 10.0
    sup = Supervisor(CFG)
    assert g.hold_reason(now, healthy(now), sup, 0.0) == "supervisor starting"
    in_can_mode(sup).ready(1.0)
    assert g.hold_reason(now, healthy(now), sup, 0.0) == "supervisor armed"
    sup.operator("stop", 2.0)
    assert g.hold_reason(now, healthy(now), sup, 0.0) == "supervisor done"


def test_gate_one_event_per_transition_and_release_when_inputs_return():
    g, sup = gate_at(now=0.0), exploring()
    h = healthy(0.0)
    out = []
    for i in range(100):                      # 2 s at 50 Hz; the lidar goes silent from 0.5 s to 1.2 s
        now = 0.02 * i
        for name in h.names:
            if name != "revolutions" or not 0.5 <= now < 1.2:
                h.mark(name, now)
        if now < 0.5 or now >= 1.2:
            g.update_points(np.empty((0, 3)), now)
        out.append(g.filter(VelocityCommand(now, 0.4, 0.1), now, h, sup))
    held = [c.v_mps == 0.0 and c.omega_radps == 0.0 for c in out]
    first_zero = held.index(True)
    assert 0.02 * first_zero == pytest.approx(0.64)          # the first cycle > 0.15 s after the last one at 0.48 s
    assert all(held[first_zero:60]) and not any(held[60:])   # held until revolutions return at 1.2 s
    ev = g.take_events()
    assert kinds(ev) == ["hold", "release"]
    assert ev[0].detail.startswith("lidar stale") and ev[0].source == "safety"
    assert ev[1].detail.startswith("after 0.56 s (lidar stale 0.16 s)")
    assert g.holds["revolutions"] == 1


def test_held_command_is_a_zero_stamped_now():
    g = gate_at()
    sup = Supervisor(CFG)
    cmd = g.filter(VelocityCommand(9.0, 0.5, 0.5), 10.0, healthy(10.0), sup)
    assert (cmd.stamp_s, cmd.v_mps, cmd.omega_radps) == (10.0, 0.0, 0.0)
    assert g.held and g.held_reason == "supervisor starting"


# ---------------------------------------------------------------------------------------------------- stop zone
def test_wall_just_ahead_holds_forward_but_not_reverse_or_turning():
    g, sup, now = gate_at(wall(A + 0.03)), exploring(), 10.0
    h = healthy(now)
    assert g.hold_reason(now, h, sup, 0.3) == "stop zone: 50 points 0.03 m ahead"
    assert gate_at(wall(A + 0.005)).hold_reason(now, h, sup, 0.02) is not None   # at the in-place limit: gated
    assert g.hold_reason(now, h, sup, -0.2) is None           # reversing away from it
    assert g.hold_reason(now, h, sup, 0.0) is None            # turning in place
    assert g.hold_reason(now, h, sup, 0.019) is None
    back = gate_at(wall(-(A + 0.03)))
    assert back.hold_reason(now, h, sup, -0.2) == "stop zone: 50 points 0.03 m behind"
    assert back.hold_reason(now, h, sup, 0.3) is None


def test_zone_grows_with_speed():
    g, sup, now = gate_at(wall(A + 0.15)), exploring(), 10.0
    h = healthy(now)
    assert g.hold_reason(now, h, sup, 0.4) is None            # 0.01 + 0.07 * 0.4 + 0.4**2 / 4 = 0.078 m deep
    assert g.hold_reason(now, h, sup, 0.7) is not None        # 0.01 + 0.049 + 0.1225 = 0.18 m deep
    assert g.zone.depth_m(1.0) == pytest.approx(0.01 + 0.07 + 0.25)   # margin + latency + braking at 2 m/s^2


def test_points_inside_the_body_beside_it_below_or_above_do_not_hold():
    sup, now = exploring(), 10.0
    h = healthy(now)
    body = np.column_stack((np.linspace(-A, A, 200), np.linspace(-B, B, 200), np.full(200, 0.3)))
    door = np.vstack([wall(x, 20, y_half=0.0) + [0, s * 0.32, 0] for x in np.linspace(A + 0.005, A + 0.05, 10)
                      for s in (-1, 1)])                       # jambs at |y| = 0.32 alongside the bumper
    floor = wall(A + 0.03, z=0.02)
    high = wall(A + 0.03, z=1.2)
    for pts in (body, door, floor, high):
        assert gate_at(pts).hold_reason(now, h, sup, 0.5) is None
    assert gate_at(wall(A + 0.03, z=0.06)).hold_reason(now, h, sup, 0.5) is not None   # just above z_min
    nan = wall(A + 0.03)
    nan[:, 0] = np.nan
    assert gate_at(nan).hold_reason(now, h, sup, 0.5) is None


def test_min_points_and_disabled_zone():
    sup, now = exploring(), 10.0
    h = healthy(now)
    assert gate_at(wall(A + 0.03, n=2)).hold_reason(now, h, sup, 0.5) is None
    assert gate_at(wall(A + 0.03, n=3)).hold_reason(now, h, sup, 0.5) == "stop zone: 3 points 0.03 m ahead"
    assert gate_at(wall(A + 0.03), enabled=False).hold_reason(now, h, sup, 0.5) is None


def test_zone_holds_on_old_or_missing_points_only_when_driving():
    sup, now = exploring(), 10.0
    g = SafetyGate(CFG, ROBOT)
    assert g.hold_reason(now, healthy(now), sup, 0.5) == "stop zone: no points yet"
    assert g.hold_reason(now, healthy(now), sup, 0.0) is None
    g.update_points(np.empty((0, 3)), now - 0.3)
    assert g.hold_reason(now, healthy(now), sup, 0.5) == "stop zone: points 0.30 s old"
    with pytest.raises(ValueError):
        g.update_points(np.zeros((4, 2)), now)


def test_scan2d_conversion_and_a_planar_wall():
    angles = np.deg2rad(np.arange(-180.0, 180.0, 0.5))
    ranges = np.full(angles.shape, np.nan)
    no_return = np.zeros(angles.shape, dtype=bool)
    ahead = np.abs(angles) < np.deg2rad(20)
    ranges[ahead] = (A + 0.03) / np.cos(angles[ahead])          # a wall 3 cm beyond the bumper
    no_return[~ahead] = True
    scan = PlanarScan(10.0, angles, ranges, no_return, 4.0)
    pts = scan_points(scan, 0.4)
    assert pts.shape == (int(ahead.sum()), 3)
    assert np.allclose(pts[:, 0], A + 0.03) and np.allclose(pts[:, 2], 0.4)
    assert np.allclose(pts[:, 1], (A + 0.03) * np.tan(angles[ahead]))
    g = SafetyGate(CFG, ROBOT)
    g.update_scan(scan, 0.4, 10.0)
    reason = g.hold_reason(10.0, healthy(10.0), exploring(), 0.3)
    assert reason is not None and reason.startswith("stop zone:") and "0.03 m ahead" in reason


def test_cloud_points_stacks_a_point_cloud():
    from runtime.messages import PointCloud
    n = 5
    z8 = np.zeros(n, np.uint8)
    cloud = PointCloud(0.0, np.arange(n, dtype=np.float32), np.ones(n, np.float32), np.full(n, 2, np.float32),
                       z8, z8, z8, np.zeros(n), z8)
    pts = cloud_points(cloud)
    assert pts.shape == (5, 3) and pts[3].tolist() == [3.0, 1.0, 2.0]


def test_zone_update_is_fast_for_a_revolution():
    rng = np.random.default_rng(0)
    pts = np.column_stack((rng.uniform(-6, 6, 30_000), rng.uniform(-6, 6, 30_000),
                           rng.uniform(-0.3, 2.0, 30_000))).astype(np.float32)
    g = SafetyGate(CFG, ROBOT)
    best = math.inf
    for _ in range(20):
        t0 = time.perf_counter()
        g.update_points(pts, 1.0)
        g.hold_reason(1.0, healthy(1.0), exploring(), 0.5)
        best = min(best, time.perf_counter() - t0)
    print(f"stop zone: update + check of 30k points {best * 1e3:.3f} ms (best of 20)")
    # correctness on the same cloud: brute force
    x, y, z = pts[:, 0], pts[:, 1], pts[:, 2]
    depth = g.zone.depth_m(0.5)
    brute = int(((x > A) & (x <= A + depth) & (np.abs(y) <= B) & (z >= 0.05) & (z <= 1.0)).sum())
    hit = g.zone.check(0.5)
    assert (hit[0] if hit else 0) == brute and brute > 0


# ---------------------------------------------------------------------------------------------------- config
def test_defaults_and_the_robot_toml_table():
    assert CFG.autostart is False and CFG.return_to_start is True
    assert (CFG.lidar_stale_s, CFG.odometry_stale_s, CFG.base_feedback_stale_s, CFG.map_stale_s) == (0.15, 0.1, 0.1, 1.0)
    assert CFG.stop_zone == StopZoneConfig()
    assert Settings().safety == CFG
    settings, _ = load_settings(REPO / "configs" / "robot.toml")
    assert settings.safety == CFG                                    # robot.toml documents the defaults
    assert from_dict(SafetyConfig, {}) == CFG


def test_sim_toml_autostarts():
    from drivers.sim.harness.runs import load_config
    settings, _ = load_config(REPO / "configs" / "sim.toml")
    assert settings.safety.autostart is True


def test_bad_values_are_one_line_value_errors():
    with pytest.raises(ValueError) as exc:
        SafetyConfig(lidar_stale_s=-0.1)
    assert "lidar_stale_s" in str(exc.value) and "\n" not in str(exc.value)
    for bad in ({"battery_stop_v": 24.0}, {"battery_hold_s": -1.0}, {"max_control_failures": 0},
                {"battery_return_soc_pct": 120.0}):
        with pytest.raises(ValueError):
            SafetyConfig(**bad)
    with pytest.raises(ValueError):
        StopZoneConfig(z_min_m=1.0, z_max_m=0.5)
    with pytest.raises(ConfigError) as exc:
        settings_from_dict({"safety": {"map_stale_s": -1.0}})
    assert "safety" in str(exc.value) and "map_stale_s" in str(exc.value) and "\n" not in str(exc.value)


def test_unknown_keys_in_safety_are_rejected():
    with pytest.raises(ConfigError, match=r"safety\.autostrat: unknown key"):
        settings_from_dict({"safety": {"autostrat": True}})
    with pytest.raises(ConfigError, match=r"safety\.stop_zone\.depth: unknown key"):
        settings_from_dict({"safety": {"stop_zone": {"depth": 0.1}}})
    with pytest.raises(ConfigError, match=r"safety\.autostart: expected bool"):
        settings_from_dict({"safety": {"autostart": "yes"}})
