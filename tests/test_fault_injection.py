"""Fault injection (issue 10, "Proof"), lock-step: each fault ends in its safe state, checked from the CAN frames on
the bus.

The real runtime runs against the simulated world, base and lidar on one simulated clock (the lock-step loop of
drivers/sim/closed_loop.py, stepped here every 10 ms so a fault can be injected between any two ticks). A third
python-can ``virtual`` bus on the same channel sees every frame both sides send; every sender keeps its frames'
own timestamps (the simulated time they were made), so "the first zero 0x111 on the bus within 200 ms of the
fault" is measured from the frames themselves and holds exactly: no wall clock anywhere. The same bench also sends
the garbage of the CAN burst test.

The threaded and cross-process faults (SIGTERM, a hung loop, a full disk while recording) are in
tests/test_fault_injection_live.py.
"""
from __future__ import annotations

import dataclasses
import errno
import math
from dataclasses import dataclass

import can
import numpy as np
import pytest

from drivers.scout import codec as c
from drivers.sim.harness import lockstep as closed_loop
from drivers.sim.harness.lockstep import LockstepSim, RunSpec, ScanQueue
from drivers.sim.sim_config import SimSensorConfig
from drivers.sim.vlp16 import SimVlp16
from runtime.app import Runtime
from runtime.settings import Settings
from runtime.warmup import warm_up
from tests.conftest import FIXTURES, REPO

SMALL = FIXTURES / "closed_loop_small" / "dm_train_img_4672_c8.yaml"   # explored in ~4.5 s, back at ~13 s
DEMO = REPO / "drivers" / "sim" / "maps" / "dm_train_img_1605_c10.yaml"  # still exploring at 40 s
TICK_S = 0.01
BOUND_S = 0.2          # issue 10: zero within 200 ms of the fault, measured to the first zero 0x111 on the bus
MOVING = 0.05          # |v| (m/s) or |omega| (rad/s) above this: the command drives
EPS = 1e-6
# a low reading counts from the first 0x211 (10 Hz) below the threshold and trips at a 0x211 once it has held:
# up to two 0x211 periods after the hold, plus the tick that reads it
BATTERY_LAG_S = 2 * 0.1 + TICK_S


@dataclass(frozen=True)
class Cmd:
    t: float           # the frame's own stamp: the simulated time it was sent
    v: float
    w: float

    @property
    def zero(self) -> bool:
        return self.v == 0.0 and self.w == 0.0

    @property
    def moving(self) -> bool:
        return abs(self.v) > MOVING or abs(self.w) > MOVING


class Bench:
    """The lock-step loop with fault hooks, and a listener on the bus."""

    def __init__(self, map_yaml=SMALL, *, explorer: str = "frontier", sensor: str = "scan2d",
                 settings: Settings | None = None) -> None:
        self.sim = LockstepSim(RunSpec(map_yaml=map_yaml, explorer=explorer, tick_s=TICK_S), settings or Settings(),
                               SimSensorConfig(sensor=sensor))
        for bus in (self.sim.base_bus, self.sim.runtime_bus):
            bus.preserve_timestamps = True           # frames keep the simulated stamp they were encoded with
        self.bus = can.Bus(interface="virtual", channel=self.sim.base_bus.channel_id, preserve_timestamps=True)
        self.codec = c.ScoutCodec()
        self.lidar_connected = True                  # False: the sensor spins on, nothing reaches the runtime
        self.commands: list[Cmd] = []                # every 0x111 on the bus
        self.system_states: list[tuple[float, dict]] = []   # every 0x211 (stamp, signals)
        self.feedback_s: list[float] = []            # stamps of every 0x211 / 0x221 / 0x311

    @property
    def t(self) -> float:
        return self.sim.clock.now()

    @property
    def rt(self) -> Runtime:
        return self.sim.runtime

    @property
    def base(self):
        return self.sim.base

    def step(self) -> None:
        sim = self.sim
        t = sim.clock.advance(TICK_S)
        sim.base.step(TICK_S, t)
        if not sim.world.try_move(t, *sim.base.pose):
            sim.base.refuse_move(*sim.world.pose)
        if isinstance(sim.lidar, SimVlp16):
            batch = sim.lidar.packets_until(t, sim.world.history)
            if self.lidar_connected:
                for payload, stamp in zip(batch.payloads(), batch.send_s.tolist()):
                    sim.queue.push(payload, stamp)
        else:
            scans = sim.lidar.scans_until(t, sim.world.history)
            if self.lidar_connected:
                sim.queue.push(scans)
        sim.runtime.step(t)
        self._listen()

    def _listen(self) -> None:
        while (msg := self.bus.recv(timeout=0)) is not None:
            if msg.arbitration_id == c.MOTION_COMMAND:
                s = self.codec.decode(msg).signals
                self.commands.append(Cmd(msg.timestamp, s["linear_velocity_mps"], s["angular_velocity_radps"]))
            elif msg.arbitration_id in (c.SYSTEM_STATE, c.MOTION_STATE, c.ODOMETRY):
                self.feedback_s.append(msg.timestamp)
                if msg.arbitration_id == c.SYSTEM_STATE:
                    self.system_states.append((msg.timestamp, self.codec.decode(msg).signals))

    def run_for(self, seconds: float) -> None:
        end = self.t + seconds - EPS
        while self.t < end:
            self.step()

    def run_until(self, predicate, timeout_s: float) -> bool:
        end = self.t + timeout_s
        while not predicate():
            if self.t >= end:
                return False
            self.step()
        return True

    def drive_until_moving(self, not_before_s: float) -> float:
        """Run past ``not_before_s`` until the robot explores and its last command drives; returns that time."""
        assert self.run_until(lambda: self.t >= not_before_s and self.state == "exploring" and self.commands
                              and self.commands[-1].moving, 30.0), "the robot never drove off"
        return self.t

    @property
    def state(self) -> str:
        return self.rt.supervisor.state.value

    def since(self, t: float) -> list[Cmd]:
        return [m for m in self.commands if m.t >= t - EPS]

    def first_zero(self, t: float) -> Cmd:
        return next(m for m in self.since(t) if m.zero)

    def events(self, kind: str, source: str | None = None) -> list:
        return [e for e in self.rt.events if e.kind == kind and (source is None or e.source == source)]

    def last_mark(self, name: str) -> float:
        return self.t - self.rt.health.age_s(name, self.t)

    def close(self) -> None:
        self.rt.shutdown(self.t)
        for bus in (self.bus, self.sim.base_bus, self.sim.runtime_bus):
            bus.shutdown()


@pytest.fixture
def bench():
    made: list[Bench] = []

    def make(*args, **kw) -> Bench:
        made.append(Bench(*args, **kw))
        return made[-1]
    yield make
    for b in made:
        b.close()


def assert_all_zero(cmds: list[Cmd], what: str) -> None:
    moving = [m for m in cmds if not m.zero]
    assert not moving, f"{what}: {len(moving)} non-zero 0x111 frames, first {moving[0]}"


def assert_resumes(b: Bench, within_s: float, what: str) -> float:
    t0 = b.t
    assert b.run_until(lambda: bool(b.since(t0)) and b.commands[-1].moving, within_s), \
        f"{what}: no driving 0x111 within {within_s} s (state {b.state}, gate {b.rt.gate.held_reason})"
    return b.t - t0


# ----------------------------------------------------------------------------------------------- lidar silence
def test_lidar_silence_zero_within_200ms_of_the_last_revolution_then_motion_resumes(bench):
    b = bench(sensor="packets")                      # the real VLP-16 bytes through the real decoder
    t_fault = b.drive_until_moving(2.0)
    last_rev = b.last_mark("revolutions")            # the last revolution the runtime had: the fault's start
    assert t_fault - last_rev <= 0.1 + TICK_S, "a revolution ends every 0.1 s"
    b.lidar_connected = False
    b.run_for(1.0)
    zero = b.first_zero(t_fault)
    assert zero.t - last_rev <= BOUND_S + EPS, f"first zero {zero.t - last_rev:.3f} s after the last revolution"
    assert zero.t - t_fault <= BOUND_S + EPS
    assert_all_zero(b.since(zero.t), "lidar silent")
    assert any("lidar stale" in e.detail for e in b.events("hold", "safety"))
    b.lidar_connected = True
    back_s = assert_resumes(b, 3.0, "lidar back")
    assert b.state == "exploring"
    print(f"lidar silence: zero {1e3 * (zero.t - last_rev):.0f} ms after the last revolution "
          f"({1e3 * (zero.t - t_fault):.0f} ms after the last packet); driving again {back_s:.2f} s after it returned")


# ----------------------------------------------------------------------------------------------- base feedback
def test_base_feedback_silence_zero_within_200ms_then_motion_resumes(bench):
    b = bench()
    t_fault = b.drive_until_moving(1.5)
    b.base.feedback_silent = True                    # 0x211 / 0x221 / 0x311 stop; the base still obeys 0x111
    b.run_for(1.0)
    last_fb = max(s for s in b.feedback_s if s <= t_fault + EPS)
    assert not [s for s in b.feedback_s if s > t_fault + EPS], "the base went on talking"
    zero = b.first_zero(t_fault)
    assert zero.t - last_fb <= BOUND_S + EPS, f"first zero {zero.t - last_fb:.3f} s after the last feedback frame"
    assert_all_zero(b.since(zero.t), "base silent")
    assert b.base.commands_received > 0 and b.base.velocity == (0.0, 0.0), "the base itself must have stopped"
    b.base.feedback_silent = False
    back_s = assert_resumes(b, 3.0, "feedback back")
    assert b.state == "exploring"
    print(f"base feedback silence: zero {1e3 * (zero.t - last_fb):.0f} ms after the last feedback frame; "
          f"driving again {back_s:.2f} s after it returned")


# ----------------------------------------------------------------------------------------------- garbage burst


def garbage(rng: np.random.Generator, n: int) -> tuple[list[can.Message], dict[str, int]]:
    """``n`` malformed frames: unknown ids with random payloads, the base's feedback ids with a wrong DLC, extended
    ids, remote frames and (not bus-off) error frames; never a well-formed frame of a known id, never a protocol V1
    id (one of those is a V1 base: motion off for good, by design) and nothing the base would obey."""
    codec = c.ScoutCodec()
    known = set(c.V1_IDS) | {fid for fid in range(0x800) if codec.message_name(fid) is not None}
    unknown = np.array([i for i in range(0x800) if i not in known])
    feedback = [c.SYSTEM_STATE, c.MOTION_STATE, c.ODOMETRY, c.BMS_BASIC, c.MOTION_COMMAND]
    frames, expect = [], {"unknown_id": 0, "wrong_dlc": 0, "extended_id": 0, "remote_frame": 0, "error_frame": 0}
    for i in range(n):
        kind = ("unknown_id", "wrong_dlc", "extended_id", "remote_frame", "error_frame")[i % 5]
        data = rng.integers(0, 256, 8, dtype=np.uint8).tobytes()
        if kind == "unknown_id":
            msg = can.Message(arbitration_id=int(rng.choice(unknown)), data=data[: int(rng.integers(0, 9))],
                              is_extended_id=False)
        elif kind == "wrong_dlc":
            fid = feedback[int(rng.integers(len(feedback)))]
            msg = can.Message(arbitration_id=fid, data=data[: int(rng.integers(0, 8))], is_extended_id=False)
            if fid == c.MOTION_COMMAND:
                kind = None                          # a host id: the runtime skips it as its own looped frame
        elif kind == "extended_id":
            msg = can.Message(arbitration_id=int(rng.integers(0x800, 1 << 29)), data=data, is_extended_id=True)
        elif kind == "remote_frame":
            msg = can.Message(arbitration_id=c.SYSTEM_STATE, is_remote_frame=True, dlc=8, is_extended_id=False)
        else:
            msg = can.Message(arbitration_id=0x04, data=data, is_error_frame=True, is_extended_id=False)
        frames.append(msg)
        if kind is not None:
            expect[kind] += 1
    return frames, expect


def test_can_garbage_burst_is_counted_and_changes_nothing_on_the_bus(bench):
    clean, dirty = bench(), bench()
    t0 = 1.0
    for b in (clean, dirty):
        b.run_for(t0)
    assert dirty.commands and dirty.commands == clean.commands
    rng = np.random.default_rng(7)
    before = dict(dirty.rt.base.stats.rx_rejected)
    expect = {}
    for k in range(50):                              # 0.5 s: 500 frames in the first tick, then 40 a tick
        frames, counts = garbage(rng, 500 if k == 0 else 40)
        for f in frames:
            dirty.bus.send(f)
        for key, n in counts.items():
            expect[key] = expect.get(key, 0) + n
        for b in (clean, dirty):
            b.step()
    for b in (clean, dirty):
        b.run_for(1.5)
    rejected = {k: v - before.get(k, 0) for k, v in dirty.rt.base.stats.rx_rejected.items()}
    assert rejected == {k: v for k, v in expect.items() if v}, rejected
    assert sum(expect.values()) > 2000
    assert dirty.state == "exploring"
    assert dirty.commands == clean.commands, "garbage on the bus changed what the runtime sent"
    burst = [m for m in dirty.since(t0) if m.t <= t0 + 0.5]
    assert burst and sum(m.moving for m in burst) >= 0.8 * len(burst), "the robot did not keep driving"
    intervals = np.diff([m.t for m in dirty.since(t0)])
    assert intervals.max() <= 0.02 + EPS, "0x111 kept its 50 Hz"
    assert len(dirty.events("rx_rejected", "scout")) <= len(expect), "one event per kind of garbage, not per frame"
    assert not dirty.events("bus_error")
    print(f"garbage: {sum(expect.values())} rejected frames {rejected}; 0x111 identical to the clean run, "
          f"{sum(m.moving for m in burst)}/{len(burst)} driving during the burst")


# ----------------------------------------------------------------------------------------------- bus error
class FailOnce:
    """Replace ``bus.<method>`` so that its next call, once armed, raises ``exc``; otherwise the bus's own."""

    def __init__(self, bus: can.BusABC, method: str, exc: BaseException) -> None:
        self.original = getattr(bus, method)
        self.exc = exc
        self.armed = False
        self.fired = 0
        setattr(bus, method, self)

    def __call__(self, *args, **kw):
        if self.armed:
            self.armed = False
            self.fired += 1
            raise self.exc
        return self.original(*args, **kw)


@pytest.mark.parametrize("method, exc", [
    ("send", can.CanOperationError("Failed to transmit: No buffer space available")),
    ("recv", OSError(errno.ENOBUFS, "No buffer space available")),
], ids=["send-CanOperationError", "recv-ENOBUFS"])
def test_bus_error_is_an_event_the_bus_reopens_and_the_run_goes_on(bench, method, exc):
    b = bench()
    fault = FailOnce(b.sim.runtime_bus, method, exc)
    t_fault = b.drive_until_moving(1.5)
    fault.armed = True
    b.run_for(1.0)
    assert fault.fired == 1
    errors, reopened = b.events("bus_error", "scout"), b.events("bus_reopened", "scout")
    assert len(errors) == 1 and len(reopened) == 1, b.rt.event_counts
    t_err, t_open = errors[0].stamp_s, reopened[0].stamp_s
    assert t_open - t_err == pytest.approx(b.sim.settings.base.reopen_backoff_min_s, abs=TICK_S + EPS)
    assert b.rt.driver.reopens == 1
    after = b.since(t_err + EPS)
    assert after and after[0].t >= t_open - EPS, "nothing is sent while the bus is down"
    first = after[0]
    # a reopen forgets the base (CAN mode unconfirmed) and the ramp: the first frame after it starts from rest
    robot, period = b.sim.settings.robot, b.sim.settings.base.command_period_s
    assert abs(first.v) <= robot.max_accel_mps2 * 2 * period + 1e-3, first
    assert abs(first.w) <= robot.max_alpha_radps2 * 2 * period + 1e-3, first
    back_s = assert_resumes(b, 2.0, "after the reopen")
    assert b.state == "exploring"
    print(f"bus error ({method}): gap {1e3 * (first.t - t_err):.0f} ms, first frame after it {first}, "
          f"driving again {back_s:.2f} s later (fault at {t_fault:.2f} s)")


# ----------------------------------------------------------------------------------------------- RC / E-stop
@pytest.mark.parametrize("fault, resume", [("rc", "resume"), ("estop", "start")])
def test_rc_takeover_and_estop_pause_with_zero_and_resume_only_by_the_operator_in_can_mode(bench, fault, resume):
    b = bench()
    t_fault = b.drive_until_moving(1.5)
    if fault == "rc":
        b.base.rc_active = True                      # 0x211 control mode 3
        reported = lambda s: s["control_mode"] == c.MODE_RC            # noqa: E731
    else:
        b.base.estop = True                          # 0x211 vehicle state 1
        reported = lambda s: s["vehicle_state"] == c.VEHICLE_ESTOP     # noqa: E731
    b.run_for(0.5)
    t_report = next(t for t, s in b.system_states if t >= t_fault - EPS and reported(s))
    zero = b.first_zero(t_fault)
    assert zero.t - t_report <= TICK_S + EPS, f"zero {zero.t - t_report:.3f} s after the 0x211 that reported it"
    assert zero.t - t_fault <= BOUND_S + EPS
    assert b.state == "paused"
    b.rt.operator(resume, b.t)                       # refused: the base is not ours to drive
    b.run_for(0.5)
    assert b.state == "paused" and b.events("refused", "safety")
    if fault == "rc":
        b.base.rc_active = False
    else:
        b.base.estop = False
    b.run_for(1.0)
    assert b.events("rc_released" if fault == "rc" else "vehicle_normal", "scout")
    assert b.state == "paused", "a release is not a resume"
    assert_all_zero(b.since(zero.t), f"{fault} until the operator's {resume}")
    b.rt.operator(resume, b.t)
    assert b.state == "exploring"
    back_s = assert_resumes(b, 3.0, f"after the operator's {resume}")
    print(f"{fault}: zero {1e3 * (zero.t - t_report):.0f} ms after the 0x211 reporting it "
          f"({1e3 * (zero.t - t_fault):.0f} ms after the injection); driving {back_s:.2f} s after {resume}")


# ----------------------------------------------------------------------------------------------- low battery
def odom_distance(b: Bench) -> float:
    pose = b.rt.autonomy.poses.latest
    return math.hypot(pose.x_m, pose.y_m)


def test_low_battery_returns_to_the_start_then_stops(bench):
    b = bench(DEMO)
    cfg = b.sim.settings.safety
    b.drive_until_moving(3.0)
    b.base.battery_voltage_v = cfg.battery_return_v - 0.5          # a sag shorter than the hold: nothing
    b.run_for(cfg.battery_hold_s - 1.0)
    b.base.battery_voltage_v = 25.6
    b.run_for(0.5)
    assert b.state == "exploring" and not b.events("battery_low")
    assert b.run_until(lambda: odom_distance(b) > 1.5, 30.0), "the robot never got away from the start"
    t_low = b.t
    b.base.battery_voltage_v = cfg.battery_return_v - 0.5          # above battery_stop_v
    assert b.run_until(lambda: b.state == "returning", cfg.battery_hold_s + 1.0)
    assert cfg.battery_hold_s - EPS <= b.t - t_low <= cfg.battery_hold_s + BATTERY_LAG_S
    away_m = odom_distance(b)
    assert b.run_until(lambda: b.state == "done", 120.0), f"not back: {odom_distance(b):.2f} m from the start"
    t_done = b.t
    b.run_for(1.0)
    assert b.events("returned", "autonomy") and not b.events("return_failed")
    assert odom_distance(b) <= b.sim.settings.autonomy.goal_tolerance_m + 0.05
    truth = math.hypot(b.sim.world.pose[0] - b.sim.world.start[0], b.sim.world.pose[1] - b.sim.world.start[1])
    assert truth <= b.sim.settings.autonomy.goal_tolerance_m + 0.15, f"true pose {truth:.2f} m from the start"
    zero = b.first_zero(t_done)
    assert zero.t - t_done <= 0.02 + EPS
    assert_all_zero(b.since(zero.t), "done")
    assert b.base.velocity == (0.0, 0.0)
    print(f"low battery: returning {b.events('battery_low')[0].stamp_s - t_low:.2f} s after the sag began, "
          f"{away_m:.2f} m from the start; back and done at {t_done - t_low:.1f} s; zero at once")


def test_critical_battery_stops_where_it_is(bench):
    b = bench(DEMO)
    cfg = b.sim.settings.safety
    b.drive_until_moving(3.0)
    t_low = b.t
    b.base.battery_voltage_v = cfg.battery_stop_v - 0.5
    assert b.run_until(lambda: b.state == "done", cfg.battery_hold_s + 1.0)
    t_done = b.t
    assert cfg.battery_hold_s - EPS <= t_done - t_low <= cfg.battery_hold_s + BATTERY_LAG_S
    assert b.events("battery_critical") and not b.events("return_started")
    where = b.sim.world.pose
    v_done = abs(b.base.velocity[0])
    b.run_for(2.0)
    zero = b.first_zero(t_done - TICK_S)
    assert zero.t - t_done <= TICK_S + EPS
    assert_all_zero(b.since(zero.t), "battery critical")
    moved = math.hypot(b.sim.world.pose[0] - where[0], b.sim.world.pose[1] - where[1])
    # where it is = no farther than the base's own braking from the speed it had: one tick of latency plus
    # v^2 / (2 a) at the simulated motors' deceleration, and 1 cm (a stop is a stop, not a parking manoeuvre)
    braking = v_done * TICK_S + v_done ** 2 / (2.0 * b.base.config.max_decel_mps2) + 0.01
    assert moved <= braking, f"moved {moved:.3f} m after the stop from {v_done:.2f} m/s (braking {braking:.3f} m)"
    assert abs(b.base.velocity[0]) < 1e-6                  # and it stays stopped
    print(f"critical battery: done {t_done - t_low:.2f} s after the drop, zero at once, moved {1e3 * moved:.0f} mm "
          f"from {v_done:.2f} m/s")


# ----------------------------------------------------------------------------------------------- corrupt model
@pytest.fixture
def corrupt_model(tmp_path):
    path = tmp_path / "corrupt.onnx"
    path.write_bytes(np.random.default_rng(3).integers(0, 256, 4096, dtype=np.uint8).tobytes())
    return path


def with_model(path) -> Settings:
    s = Settings()
    policy = dataclasses.replace(s.explore.policy, model_path=str(path))
    return dataclasses.replace(s, explore=dataclasses.replace(s.explore, policy=policy))


def test_corrupt_model_hybrid_explores_frontier_only_with_an_event(bench, corrupt_model):
    b = bench(explorer="hybrid", settings=with_model(corrupt_model))
    b.drive_until_moving(1.5)
    b.run_for(1.0)
    refused = b.events("model_refused")
    assert len(refused) == 1 and str(corrupt_model) in refused[0].detail
    assert b.state == "exploring" and b.rt.autonomy.explorer.session is None
    assert sum(m.moving for m in b.since(1.0)) > 20


@pytest.mark.parametrize("content", ["random", "truncated", "empty", "missing"])
def test_corrupt_model_dqn_in_the_runtime_becomes_frontier_never_a_crash(tmp_path, corrupt_model, content,
                                                                         monkeypatch):
    path = {"random": corrupt_model, "missing": tmp_path / "absent.onnx"}.get(content, tmp_path / f"{content}.onnx")
    if content == "truncated":
        shipped = (REPO / "runtime" / "models" / "hexplore_dqn.onnx").read_bytes()
        path.write_bytes(shipped[: len(shipped) // 2])
    elif content == "empty":
        path.write_bytes(b"")
    settings = with_model(path)
    if content == "random":                          # the whole lock-step loop, driving
        # warm the frontier explorer instead: warm_up("dqn") itself would raise (it is the runtime's fallback
        # that is under test here)
        monkeypatch.setattr(closed_loop, "warm_up", lambda _name, s: warm_up("frontier", s))
        b = Bench(explorer="dqn", settings=settings)
        try:
            b.drive_until_moving(1.5)
            assert b.state == "exploring"
            assert len(b.events("model_refused", "runtime")) == 1
        finally:
            b.close()
        return
    channel = f"fault-model-{content}"
    bus, other = can.Bus(interface="virtual", channel=channel), can.Bus(interface="virtual", channel=channel)
    try:
        rt = Runtime(settings, bus, "dqn", scans=ScanQueue())
        for k in range(5):
            rt.step(0.01 * (k + 1))
        refused = [e for e in rt.events if e.kind == "model_refused"]
        assert len(refused) == 1 and "frontier only" in refused[0].detail and refused[0].stamp_s == 0.01
        assert type(rt.autonomy.explorer).__name__ == "FrontierExplorer"
        rt.shutdown(0.1)
    finally:
        bus.shutdown()
        other.shutdown()
