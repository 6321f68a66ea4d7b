"""A simulated Scout-Mini base that speaks protocol V2 on a python-can bus.

``SimulatedScoutBase.step(dt_s, now)`` consumes the host's pending frames (0x421 mode, 0x111 motion, 0x441 error
clear; it ignores everything else, including its own frames looped back by udp_multicast), integrates skid-steer
kinematics, and emits 0x211 (10 Hz), 0x221 and 0x311 (50 Hz) like the real base:

* power-on in standby, where only 0x421 is obeyed; 0x111 moves it only in CAN mode, and 500 ms without one stops it;
* wheel speeds v_R/L = v -/+ omega * B/2 from the commanded (v, omega) after the base's own acceleration limits;
  the body turns at omega = (1 - slip) * (v_R - v_L) / B_eff (``slip`` = the fraction of the differential wheel
  motion lost to scrub, 0 by default), so with slip the wheels over-report rotation exactly as a skid steer does;
* 0x221 reports the base's own wheel-derived estimate (it knows nothing of slip); 0x311 carries cumulative int32 mm
  counters that start from a non-zero power-on value; 0x211 carries a rolling count.

The world simulator drives the hooks: ``pose`` / ``set_pose`` (truth, in the base's own frame), ``stop()`` and
``blocked`` (a collision), ``refuse_move()`` (the world refused the last step's move), ``rc_active``, ``estop``,
``fault_code``, ``power_cycle()``; for fault injection also ``battery_voltage_v`` (what 0x211 reports; starts at
the config's) and ``feedback_silent`` (True: the base still obeys the host's frames but sends no feedback at all,
a dead transceiver or a cut CAN-H/L from the base's side).

Against a wall (``refuse_move``) the body stays where the world left it and the base stops (no ramp). Whether the
odometers count the wheel turns of the refused step is ``contact_odometry``, a modelling choice, not a fact: a
real skid steer's wheels may spin on the floor against a wall (the encoders count, the odometry drifts: "count",
the default, so a contact in a benchmark costs what it would cost on the robot) or stall with the body ("hold":
the counters go back to their values before the refused step, so odometry stays where the body is; an
ablation). Either way the 0x221 velocity reads zero after the contact. With "hold", a 0x311 frame that fell due
inside the refused step (at most one 10 ms tick of motion, sub-mm after the first contact, since the base
restarts from rest) is followed by one that takes it back. ``SimBaseThread`` runs one
in real time on its own bus (udp_multicast across processes: ``python -m drivers.sim.scout_base --port P``).
"""
from __future__ import annotations

import math
import threading
from dataclasses import dataclass
from typing import Literal

import can

from drivers.scout import codec as c
from drivers.scout.bus import poll
from runtime.clock import Clock, MonotonicClock, RateKeeper
from runtime.config import positive


@dataclass(frozen=True)
class SimBaseConfig:
    track_width_m: float = 0.4165          # B_eff of the kinematics (and of the base's own 0x221 estimate)
    slip: float = 0.0                      # fraction of the differential wheel motion lost to scrub
    max_v_mps: float = 3.0                 # the hardware's limits (the host limits itself further)
    max_omega_radps: float = 2.5235
    max_accel_mps2: float = 2.0            # the base's own motor ramps (assumed; the host's are gentler)
    max_decel_mps2: float = 4.0
    max_alpha_radps2: float = 6.0
    command_timeout_s: float = 0.5         # Scout V2 manual: stop 500 ms after the last 0x111
    system_state_period_s: float = 0.1
    motion_state_period_s: float = 0.02
    odometry_period_s: float = 0.02
    odometer_start_m: tuple[float, float] = (1234.567, 2345.678)   # counters at power-on (not zero)
    battery_voltage_v: float = 25.6
    substep_s: float = 0.005               # integration step inside one step(dt)
    contact_odometry: Literal["count", "hold"] = "count"   # a refused move's wheel turns: counted or not

    def __post_init__(self) -> None:
        for name in ("track_width_m", "max_v_mps", "max_omega_radps", "max_accel_mps2", "max_decel_mps2",
                     "max_alpha_radps2", "command_timeout_s", "system_state_period_s", "motion_state_period_s",
                     "odometry_period_s", "substep_s"):
            positive(name, getattr(self, name))
        if not 0.0 <= self.slip < 1.0:
            raise ValueError(f"slip must be in [0, 1) (got {self.slip})")
        if self.contact_odometry not in ("count", "hold"):
            raise ValueError(f"contact_odometry must be 'count' or 'hold' (got {self.contact_odometry!r})")


def _toward(cur: float, target: float, up: float, down: float, h: float) -> float:
    limit = (up if cur * target >= 0 and abs(target) > abs(cur) else down) * h
    return cur + max(-limit, min(limit, target - cur))


def _int32_mm(m: float) -> float:
    """A cumulative distance as the base sends it: whole mm, wrapped to int32, back in metres."""
    mm = math.floor(m * 1000.0 + 1e-6)
    return (((mm + (1 << 31)) % (1 << 32)) - (1 << 31)) / 1000.0


class SimulatedScoutBase:
    def __init__(self, bus: can.BusABC, config: SimBaseConfig = SimBaseConfig(), start_s: float = 0.0,
                 codec: c.ScoutCodec | None = None) -> None:
        self.bus = bus
        self.config = config
        self.codec = codec or c.ScoutCodec()
        self.x_m = self.y_m = self.yaw_rad = 0.0
        self.mode = c.MODE_STANDBY
        self.rc_active = False
        self.estop = False
        self.fault_code = 0
        self.blocked = False
        self.battery_voltage_v = config.battery_voltage_v
        self.feedback_silent = False
        self.now_s = start_s
        self.commands_received = 0
        self.timeouts = 0
        self.distance_m = 0.0                  # true path length of the body
        self.yaw_travel_rad = 0.0              # true unwrapped rotation
        self._cmd = (0.0, 0.0)
        self._last_cmd_s = -math.inf
        self._timed_out = True
        self._vc = (0.0, 0.0)                  # the base's ramped internal command (v, omega)
        self._odo_m = list(config.odometer_start_m)
        self._odo_before_step_m = list(self._odo_m)
        self.contacts = 0                      # refused steps (refuse_move calls)
        self._count = 0
        self._next = {c.SYSTEM_STATE: start_s, c.MOTION_STATE: start_s, c.ODOMETRY: start_s}
        self._periods = ((c.SYSTEM_STATE, config.system_state_period_s), (c.MOTION_STATE, config.motion_state_period_s),
                         (c.ODOMETRY, config.odometry_period_s))          # feedback ids in emission order

    # --- hooks for the world --------------------------------------------------------------------------------
    @property
    def pose(self) -> tuple[float, float, float]:
        return self.x_m, self.y_m, self.yaw_rad

    def set_pose(self, x_m: float, y_m: float, yaw_rad: float) -> None:
        self.x_m, self.y_m, self.yaw_rad = float(x_m), float(y_m), float(yaw_rad)

    @property
    def velocity(self) -> tuple[float, float]:
        """True body (v, omega) right now."""
        v, w = self._vc
        return (0.0, 0.0) if self.blocked else (v, (1.0 - self.config.slip) * w)

    @property
    def last_command(self) -> tuple[float, float]:
        """The last (v, omega) accepted from a 0x111."""
        return self._cmd

    @property
    def control_mode(self) -> int:
        return c.MODE_RC if self.rc_active else self.mode

    def stop(self) -> None:
        """Halt at once (a collision): no ramp, the last command dropped."""
        self._vc = (0.0, 0.0)
        self._cmd = (0.0, 0.0)

    def refuse_move(self, x_m: float, y_m: float, yaw_rad: float) -> None:
        """The world refused the last ``step``'s move (a contact): back to (x, y, yaw), stopped; with
        ``contact_odometry = "hold"`` the odometers also go back to where they were before that step."""
        self.set_pose(x_m, y_m, yaw_rad)
        self.stop()
        self.contacts += 1
        if self.config.contact_odometry == "hold":
            self._odo_m = list(self._odo_before_step_m)

    @property
    def odometers_m(self) -> tuple[float, float]:
        """The (left, right) wheel counters as they stand (unrounded)."""
        return self._odo_m[0], self._odo_m[1]

    def power_cycle(self) -> None:
        """Counters back to zero, standby, no command (the host's odometry must survive it)."""
        self.stop()
        self._odo_m = [0.0, 0.0]
        self.mode = c.MODE_STANDBY
        self._last_cmd_s = -math.inf

    # --- the step -------------------------------------------------------------------------------------------
    def step(self, dt_s: float, now: float) -> None:
        """Advance from ``now - dt_s`` to ``now``: take the host's frames, integrate, emit what falls due."""
        t0 = now - dt_s
        self._odo_before_step_m = list(self._odo_m)
        for _stamp, msg in poll(self.bus, t0):
            self._on_frame(msg, t0)
        n = max(1, math.ceil(dt_s / self.config.substep_s - 1e-9))
        h = dt_s / n
        for i in range(1, n + 1):
            t = t0 + i * h
            self._integrate(h, t)
            self._emit_due(t)
        self.now_s = now

    def _on_frame(self, msg: can.Message, t: float) -> None:
        if msg.arbitration_id not in c.HOST_TO_BASE:
            return                                   # feedback ids: our own frames looped back
        r = self.codec.decode(msg)
        if isinstance(r, c.Rejected):
            return
        if r.frame_id == c.CONTROL_MODE_COMMAND and not self.rc_active:
            if r.signals["control_mode"] in (c.MODE_STANDBY, c.MODE_CAN, c.MODE_SERIAL):
                self.mode = int(r.signals["control_mode"])
        elif r.frame_id == c.ERROR_CLEAR_COMMAND:
            self.fault_code = 0
        elif r.frame_id == c.MOTION_COMMAND and self.control_mode == c.MODE_CAN:
            self._cmd = (float(r.signals["linear_velocity_mps"]), float(r.signals["angular_velocity_radps"]))
            self._last_cmd_s = t
            self._timed_out = False
            self.commands_received += 1

    def _target(self, t: float) -> tuple[float, float]:
        cfg = self.config
        if t - self._last_cmd_s > cfg.command_timeout_s:
            if not self._timed_out:
                self._timed_out = True
                self.timeouts += 1
            return 0.0, 0.0
        if self.control_mode != c.MODE_CAN or self.estop or self.blocked:
            return 0.0, 0.0
        v, w = self._cmd
        return (max(-cfg.max_v_mps, min(cfg.max_v_mps, v)),
                max(-cfg.max_omega_radps, min(cfg.max_omega_radps, w)))

    def _integrate(self, h: float, t: float) -> None:
        cfg = self.config
        tv, tw = self._target(t)
        v = _toward(self._vc[0], tv, cfg.max_accel_mps2, cfg.max_decel_mps2, h)
        w = _toward(self._vc[1], tw, cfg.max_alpha_radps2, cfg.max_alpha_radps2, h)
        self._vc = (0.0, 0.0) if (self.blocked or self.estop) else (v, w)
        v, w = self._vc
        half = 0.5 * w * cfg.track_width_m
        self._odo_m[0] += (v - half) * h          # the wheels turn as commanded...
        self._odo_m[1] += (v + half) * h
        ds, dyaw = v * h, (1.0 - cfg.slip) * w * h   # ...the body turns less by the scrub
        if abs(dyaw) < 1e-12:
            self.x_m += ds * math.cos(self.yaw_rad)
            self.y_m += ds * math.sin(self.yaw_rad)
        else:
            r = ds / dyaw
            self.x_m += r * (math.sin(self.yaw_rad + dyaw) - math.sin(self.yaw_rad))
            self.y_m -= r * (math.cos(self.yaw_rad + dyaw) - math.cos(self.yaw_rad))
        self.yaw_rad = math.atan2(math.sin(self.yaw_rad + dyaw), math.cos(self.yaw_rad + dyaw))
        self.distance_m += abs(ds)
        self.yaw_travel_rad += dyaw

    def _emit_due(self, t: float) -> None:
        due = self._next
        for fid, period in self._periods:
            at = due[fid]
            if t + 1e-9 < at:
                continue
            due[fid] = t + period if t - at > period else at + period
            if not self.feedback_silent:
                self.bus.send(self._frame(fid, t))

    def _frame(self, fid: int, t: float) -> can.Message:
        if fid == c.SYSTEM_STATE:
            self._count = (self._count + 1) % 256
            state = c.VEHICLE_ESTOP if self.estop else c.VEHICLE_NORMAL
            return self.codec.encode(fid, {"vehicle_state": state, "control_mode": self.control_mode,
                                           "battery_voltage_v": self.battery_voltage_v,
                                           "fault_code": self.fault_code, "count": self._count}, timestamp=t)
        if fid == c.MOTION_STATE:
            v, w = self._vc
            return self.codec.encode(fid, {"linear_velocity_mps": v, "angular_velocity_radps": w}, timestamp=t)
        return self.codec.encode(fid, {"left_odometer_m": _int32_mm(self._odo_m[0]),
                                       "right_odometer_m": _int32_mm(self._odo_m[1])}, timestamp=t)


class SimBaseThread:
    """Runs a simulated base in real time on its own thread (for a driver in another process)."""

    def __init__(self, base: SimulatedScoutBase, rate_hz: float = 200.0, clock: Clock | None = None) -> None:
        self.base = base
        self.clock = clock or MonotonicClock()
        self.rate_hz = rate_hz
        self.lock = threading.Lock()          # hold it to touch the base's hooks from another thread
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="sim-scout-base", daemon=True)
        self.error: BaseException | None = None

    def start(self) -> "SimBaseThread":
        self._thread.start()
        return self

    def close(self, timeout_s: float = 2.0) -> None:
        self._stop.set()
        self._thread.join(timeout_s)

    def _run(self) -> None:
        keeper = RateKeeper(self.rate_hz, self.clock)
        last = self.clock.now()
        try:
            while not self._stop.is_set():
                now = self.clock.now()
                with self.lock:
                    self.base.step(max(now - last, 1e-6), now)
                last = now
                keeper.keep_time()
        except BaseException as exc:  # keep the reason for the caller; a dead simulator must not pass silently
            self.error = exc


def main(argv: list[str] | None = None) -> int:
    """``python -m drivers.sim.scout_base --port P``: a simulated base on udp_multicast until SIGTERM or
    ``--seconds``; prints ``ready`` once the bus is open and its true final state as JSON on exit."""
    import argparse
    import json
    import signal

    from drivers.scout.bus import open_bus
    from drivers.scout.config import DEFAULT_UDP_GROUP, BusConfig

    ap = argparse.ArgumentParser(prog="python -m drivers.sim.scout_base", description=main.__doc__)
    ap.add_argument("--channel", default=DEFAULT_UDP_GROUP, help="multicast group")
    ap.add_argument("--port", type=int, required=True)
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--slip", type=float, default=0.0)
    args = ap.parse_args(argv)
    bus = open_bus(BusConfig(interface="udp_multicast", channel=args.channel, port=args.port))
    runner = SimBaseThread(SimulatedScoutBase(bus, SimBaseConfig(slip=args.slip))).start()
    done = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: done.set())
    print("ready", flush=True)
    done.wait(args.seconds)
    runner.close()
    bus.shutdown()
    b = runner.base
    print(json.dumps({"x_m": b.x_m, "y_m": b.y_m, "yaw_rad": b.yaw_rad, "distance_m": b.distance_m,
                      "commands_received": b.commands_received, "timeouts": b.timeouts, "mode": b.mode,
                      "error": repr(runner.error) if runner.error else None}), flush=True)
    return 1 if runner.error else 0


if __name__ == "__main__":
    raise SystemExit(main())
