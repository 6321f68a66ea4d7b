"""The Scout-Mini driver stage: received frames + ``now`` in, frames to send + typed messages + events out.

No sockets, threads or clocks inside: the driver (``driver.ScoutBaseDriver``, threaded on the robot, stepped in the
lock-step simulator and replay) owns the bus around it. What it does:

* enters CAN command mode: 0x421 [01] every ``mode_retry_s`` until 0x211 reports mode 1 (and again whenever the
  base falls back to standby, or after the bus was reopened);
* sends 0x111 at ``command_rate_hz``: the commanded velocity, clamped, refused if non-finite, acceleration-limited,
  and zero whenever motion is not allowed (mode unconfirmed, RC takeover, e-stop/exception, stale feedback,
  a stale command, a V1 base, after shutdown, or while the ``interlock`` (the safety gate) names a reason); an
  explicit ``stop`` and the interlock's first hold go out at once, bypassing the limit;
* decodes feedback into MotionState / OdometerReading / BaseStatus / BmsState, odometry into Pose2D (``odom``),
  and reports what goes wrong as Events, never exceptions.
"""
from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field
from typing import Callable, Iterable

import can

from runtime.messages import BaseStatus, BmsState, Event, MotionState, OdometerReading, Severity, VelocityCommand
from runtime.robot import RobotGeometry

from . import codec as c
from .command_gate import CommandGate
from .config import BaseConfig
from .odometry import MotionOdometry, WheelOdometry

SOURCE = "scout"
Rx = tuple[float, can.Message]      # (receive stamp on the injected clock, frame)

# inputs whose freshness is watched, with their nominal periods (Scout V2 manual)
WATCHED = {c.SYSTEM_STATE: ("SystemState", 0.1), c.MOTION_STATE: ("MotionState", 0.02),
           c.ODOMETRY: ("Odometry", 0.02)}
_MODE_NAMES = {0: "standby", 1: "CAN", 2: "serial", 3: "RC"}


@dataclass
class DriverStats:
    rx_frames: int = 0
    rx_decoded: int = 0
    rx_rejected: Counter = field(default_factory=Counter)   # by codec.REASONS
    rx_host_frames: int = 0          # host->base ids on the bus (udp_multicast loops our own frames back)
    tx_motion: int = 0
    tx_mode: int = 0
    commands_clamped: int = 0
    commands_refused: int = 0
    bus_errors: int = 0


@dataclass
class StepOutput:
    frames: list = field(default_factory=list)      # can.Message to send, in order
    messages: list = field(default_factory=list)    # typed runtime.messages
    events: list = field(default_factory=list)      # runtime.messages.Event

    def extend(self, other: "StepOutput") -> "StepOutput":
        self.frames += other.frames
        self.messages += other.messages
        self.events += other.events
        return self


class _Freshness:
    def __init__(self, name: str, timeout_s: float) -> None:
        self.name, self.timeout_s = name, timeout_s
        self.last_s: float | None = None
        self.stale = False

    def check(self, now: float, since_s: float) -> str | None:
        """'stale' / 'restored' on a transition, else None."""
        age = now - (self.last_s if self.last_s is not None else since_s)
        stale = age > self.timeout_s
        if stale == self.stale:
            return None
        self.stale = stale
        return "stale" if stale else "restored"


class ScoutDriverStage:
    def __init__(self, config: BaseConfig = BaseConfig(), geometry: RobotGeometry = RobotGeometry(),
                 codec: c.ScoutCodec | None = None,
                 interlock: Callable[[float, float], str | None] | None = None) -> None:
        """``interlock(now, target_v_mps)`` is asked at every tick: a reason (str) holds zero, None lets the
        command through. It is the last gate before the wire (runtime/safety.py)."""
        self.config = config
        self.interlock = interlock
        self.held_by: str | None = None                # the interlock's reason while it holds
        self.codec = codec or c.ScoutCodec()
        self.gate = CommandGate(geometry)
        self.odometry = WheelOdometry(config.track_width_m, config.odometer_max_speed_mps)
        self.motion_odometry = MotionOdometry()       # the 0x221 cross-check
        self.stats = DriverStats()
        self.fresh = {fid: _Freshness(name, period * config.stale_periods) for fid, (name, period) in WATCHED.items()}
        self.status: BaseStatus | None = None
        self.latest: dict[str, tuple[float, dict]] = {}   # other decoded frames by DBC name (RC, actuators, ...)
        self._bms_words = (0, 0)
        self._start_s: float | None = None
        self._target = (0.0, 0.0)
        self._target_stamp_s = -math.inf
        self._command_stale = True
        self._stop_pending = False
        self._shut_down = False
        self._next_cmd_s = -math.inf
        self._last_cmd_s: float | None = None
        self._next_mode_s = -math.inf
        self._mode_attempt_since: float | None = None
        self._mode_timeout_reported = False
        self._reported_rejects: set[str] = set()

    # --- state --------------------------------------------------------------------------------------------
    @property
    def control_mode(self) -> int | None:
        return self.status.control_mode if self.status else None

    @property
    def mode_confirmed(self) -> bool:
        return self.control_mode == c.MODE_CAN

    @property
    def v1_detected(self) -> bool:
        return self.codec.v1_seen

    def motion_allowed(self) -> bool:
        if self._shut_down or self.v1_detected or not self.mode_confirmed:
            return False
        if self.status.vehicle_state != c.VEHICLE_NORMAL:
            return False
        if self.config.zero_when_stale and any(self.fresh[i].stale for i in (c.SYSTEM_STATE, c.MOTION_STATE)):
            return False
        return True

    # --- commands in ----------------------------------------------------------------------------------------
    def set_command(self, v_mps: float, omega_radps: float, now: float) -> list[Event]:
        """The velocity to hold (body frame, CCW positive), valid for ``command_timeout_s``. A non-finite one is
        refused: the target becomes zero (ramped down) and the refusal is an event."""
        try:
            v, w, clamped = self.gate.clamp(float(v_mps), float(omega_radps))
        except (TypeError, ValueError) as exc:
            self.stats.commands_refused += 1
            self._target = (0.0, 0.0)
            self._target_stamp_s = now
            return [self._event(now, "command_refused", f"{exc}; holding zero", Severity.ERROR)]
        self.stats.commands_clamped += clamped
        self._target = (v, w)
        self._target_stamp_s = now
        self._command_stale = False
        return []

    def set_velocity(self, cmd: VelocityCommand) -> list[Event]:
        """``set_command`` from a VelocityCommand; its stamp is the command's age reference."""
        return self.set_command(cmd.v_mps, cmd.omega_radps, cmd.stamp_s)

    def stop(self, now: float) -> None:
        """Explicit stop: zero goes out on the next tick, without waiting for the slot or the decel limit."""
        self._target = (0.0, 0.0)
        self._target_stamp_s = now
        self.gate.hard_stop()
        self._stop_pending = True

    def shutdown(self, now: float) -> list[can.Message]:
        """Zero commands to send before closing the bus; motion stays disabled afterwards."""
        self._shut_down = True
        self.stop(now)
        self.stats.tx_motion += 1
        return [self.codec.motion_command(0.0, 0.0, timestamp=now)]

    # --- bus health -----------------------------------------------------------------------------------------
    def bus_error(self, now: float, detail: str) -> list[Event]:
        self.stats.bus_errors += 1
        return [self._event(now, "bus_error", detail, Severity.ERROR)]

    def bus_reopened(self, now: float) -> list[Event]:
        """After a reopen nothing about the base is known: wait for a fresh 0x211 and re-enter CAN mode."""
        self.status = None
        self.gate.hard_stop()
        self._next_mode_s = now
        self._mode_attempt_since = None
        return [self._event(now, "bus_reopened", "bus reopened; re-entering CAN mode", Severity.INFO)]

    # --- the step -------------------------------------------------------------------------------------------
    def step(self, received: Iterable[Rx], now: float) -> StepOutput:
        return self.receive(received).extend(self.tick(now))

    def receive(self, received: Iterable[Rx]) -> StepOutput:
        out = StepOutput()
        for stamp, msg in received:
            if self._start_s is None:
                self._start_s = stamp
            self._receive_one(stamp, msg, out)
        return out

    def tick(self, now: float) -> StepOutput:
        """Freshness, mode entry and the command slot; returns the frames due now."""
        out = StepOutput()
        if self._start_s is None:
            self._start_s = now
        self._check_freshness(now, out)
        self._mode_entry(now, out)
        self._check_interlock(now)
        self._command_slot(now, out)
        return out

    def _check_interlock(self, now: float) -> None:
        if self.interlock is None:
            return
        reason = self.interlock(now, self._target[0])
        if reason is not None and self.held_by is None:
            self.gate.hard_stop()
            self._stop_pending = True             # the first zero goes out on this tick, not at the next slot
        self.held_by = reason

    # --- internals ------------------------------------------------------------------------------------------
    def _event(self, now: float, kind: str, detail: str, severity: Severity = Severity.WARNING) -> Event:
        return Event(now, SOURCE, kind, detail, severity)

    def _receive_one(self, stamp: float, msg: can.Message, out: StepOutput) -> None:
        self.stats.rx_frames += 1
        if msg.arbitration_id in c.HOST_TO_BASE and not (msg.is_error_frame or msg.is_extended_id):
            self.stats.rx_host_frames += 1
            return
        result = self.codec.decode(msg)
        if isinstance(result, c.Rejected):
            self._rejected(stamp, result, out)
            return
        self.stats.rx_decoded += 1
        if result.frame_id in self.fresh:
            self.fresh[result.frame_id].last_s = stamp
        handler = _HANDLERS.get(result.frame_id)
        if handler is not None:
            handler(self, stamp, result.signals, out)
        else:
            self.latest[result.name] = (stamp, result.signals)

    def _rejected(self, stamp: float, r: c.Rejected, out: StepOutput) -> None:
        self.stats.rx_rejected[r.reason] += 1
        if r.reason in self._reported_rejects:
            return
        self._reported_rejects.add(r.reason)
        if r.reason == "protocol_v1":
            out.events.append(self._event(stamp, "protocol_v1", f"0x{r.frame_id:03X}: {c.V1_ERROR}", Severity.ERROR))
        else:  # the first of each kind is worth a line; the rest are counted in stats
            out.events.append(self._event(stamp, "rx_rejected", f"0x{r.frame_id:03X}: {r.detail} (first {r.reason})",
                                          Severity.INFO))

    def _on_system_state(self, stamp: float, s: dict, out: StepOutput) -> None:
        new = BaseStatus(stamp, int(s["vehicle_state"]), int(s["control_mode"]), float(s["battery_voltage_v"]),
                         int(s["fault_code"]))
        old, self.status = self.status, new
        out.messages.append(new)
        self._status_events(old, new, out)

    def _status_events(self, old: BaseStatus | None, new: BaseStatus, out: StepOutput) -> None:
        t, ev = new.stamp_s, out.events
        old_mode = old.control_mode if old else None
        if new.control_mode != old_mode:
            name = _MODE_NAMES.get(new.control_mode, str(new.control_mode))
            if old_mode == c.MODE_RC:
                ev.append(self._event(t, "rc_released", f"remote control released; base in {name} mode", Severity.INFO))
            if new.control_mode == c.MODE_CAN:
                ev.append(self._event(t, "can_mode", "CAN command mode confirmed", Severity.INFO))
                self._mode_attempt_since, self._mode_timeout_reported = None, False
            elif new.control_mode == c.MODE_RC:
                ev.append(self._event(t, "rc_takeover", "remote control has taken over; holding zero"))
            elif old_mode == c.MODE_CAN:
                ev.append(self._event(t, "mode_lost", f"base left CAN mode for {name}"))
            self._next_mode_s = min(self._next_mode_s, t)    # re-enter at once if needed
        old_state = old.vehicle_state if old else c.VEHICLE_NORMAL
        if new.vehicle_state != old_state:
            kind = {c.VEHICLE_NORMAL: "vehicle_normal", c.VEHICLE_ESTOP: "estop"}.get(new.vehicle_state,
                                                                                       "base_exception")
            sev = Severity.INFO if new.vehicle_state == c.VEHICLE_NORMAL else Severity.ERROR
            ev.append(self._event(t, kind, f"vehicle state {new.vehicle_state}", sev))
        old_fault = old.fault_code if old else 0
        if new.fault_code != old_fault:
            if new.fault_code:
                flags = [k for k, v in c.fault_flags(new.fault_code).items() if v]
                ev.append(self._event(t, "fault", f"fault word 0x{new.fault_code:04X} ({', '.join(flags) or 'raw'})",
                                      Severity.ERROR))
            else:
                ev.append(self._event(t, "fault_cleared", "fault word 0", Severity.INFO))

    def _on_motion_state(self, stamp: float, s: dict, out: StepOutput) -> None:
        v, w = float(s["linear_velocity_mps"]), float(s["angular_velocity_radps"])
        self.motion_odometry.update(stamp, v, w)
        out.messages.append(MotionState(stamp, v, w))

    def _on_odometry(self, stamp: float, s: dict, out: StepOutput) -> None:
        left, right = float(s["left_odometer_m"]), float(s["right_odometer_m"])
        out.messages.append(OdometerReading(stamp, left, right))
        upd = self.odometry.update(stamp, left, right)
        if upd.reset:
            out.events.append(self._event(stamp, "odometer_reset", "0x311 counters jumped (base power cycle?); "
                                          "pose held, new reference"))
        out.messages.append(upd.pose)

    def _on_bms_basic(self, stamp: float, s: dict, out: StepOutput) -> None:
        out.messages.append(BmsState(stamp, float(s["soc_pct"]), float(s["soh_pct"]), float(s["bms_voltage_v"]),
                                     float(s["bms_current_a"]), float(s["bms_temperature_c"]), *self._bms_words))

    def _on_bms_extended(self, stamp: float, s: dict, out: StepOutput) -> None:
        self._bms_words = ((int(s["alarm_status_1"]) << 8) | int(s["alarm_status_2"]),
                           (int(s["warning_status_1"]) << 8) | int(s["warning_status_2"]))
        self.latest["BmsExtended"] = (stamp, s)

    def _check_freshness(self, now: float, out: StepOutput) -> None:
        for fid, f in self.fresh.items():
            change = f.check(now, self._start_s)
            if change == "stale":
                seen = "never seen" if f.last_s is None else f"last {now - f.last_s:.2f} s ago"
                out.events.append(self._event(now, "stale_feedback", f"0x{fid:03X} {f.name} {seen}"))
            elif change == "restored":
                out.events.append(self._event(now, "feedback_restored", f"0x{fid:03X} {f.name}", Severity.INFO))

    def _mode_entry(self, now: float, out: StepOutput) -> None:
        if self._shut_down or self.v1_detected or self.mode_confirmed or self.control_mode == c.MODE_RC:
            return
        if self._mode_attempt_since is None:
            self._mode_attempt_since = now
        elif not self._mode_timeout_reported and now - self._mode_attempt_since > self.config.mode_entry_timeout_s:
            self._mode_timeout_reported = True
            mode = "no 0x211" if self.status is None else f"0x211 reports {_MODE_NAMES.get(self.control_mode)}"
            out.events.append(self._event(now, "mode_entry_timeout", f"CAN mode unconfirmed after "
                                          f"{self.config.mode_entry_timeout_s:.1f} s ({mode}); still trying"))
        if now >= self._next_mode_s:
            out.frames.append(self.codec.control_mode_command(c.MODE_CAN, timestamp=now))
            self.stats.tx_mode += 1
            self._next_mode_s = now + self.config.mode_retry_s

    def _command_slot(self, now: float, out: StepOutput) -> None:
        period = self.config.command_period_s
        due = now >= self._next_cmd_s - 0.25 * period
        if not (due or self._stop_pending):
            return
        self._next_cmd_s = now + period if now - self._next_cmd_s > period else self._next_cmd_s + period
        dt = period if self._last_cmd_s is None else min(max(now - self._last_cmd_s, 0.0), 2.0 * period)
        self._last_cmd_s = now
        self._stop_pending = False
        stale_cmd = now - self._target_stamp_s > self.config.command_timeout_s
        if stale_cmd and not self._command_stale:
            self._command_stale = True
            out.events.append(self._event(now, "command_stale", f"no velocity command for "
                                          f"{self.config.command_timeout_s:.2f} s; ramping to zero"))
        if self.motion_allowed() and self.held_by is None:
            target = (0.0, 0.0) if stale_cmd else self._target
            v, w = self.gate.limit(target[0], target[1], dt)
        else:
            self.gate.hard_stop()
            v = w = 0.0
        out.frames.append(self.codec.motion_command(v, w, timestamp=now))
        self.stats.tx_motion += 1


_HANDLERS = {c.SYSTEM_STATE: ScoutDriverStage._on_system_state, c.MOTION_STATE: ScoutDriverStage._on_motion_state,
             c.ODOMETRY: ScoutDriverStage._on_odometry, c.BMS_BASIC: ScoutDriverStage._on_bms_basic,
             c.BMS_EXTENDED: ScoutDriverStage._on_bms_extended}
