"""Safety: the supervisor state machine, input health and the last gate before CAN (TOML ``[safety]``).

Pure logic: no threads, sockets or clock reads; every method is handed ``now`` on the injected clock.

- ``InputHealth`` (openpilot's SubMaster): each named input (revolutions, odometry, base feedback, the map snapshot)
  has an age and a validity from its timeout, so "zero when anything is stale" holds for every input.
- ``Supervisor``: starting -> armed -> exploring -> paused -> returning -> done / faulted, fed by the warm-up, the
  operator, the base's events, the battery and the explorer. No motion after start-up unless ``autostart`` or an
  operator start; RC takeover or a base E-stop pauses, and only an operator start/resume in CAN mode with no
  E-stop or fault active resumes. Every transition is listed in one table (``Supervisor._table``); a trigger the
  table does not allow in the current state is ignored with an INFO event, never an exception.
- ``SafetyGate`` (runtime/safety_zone.py, re-exported here): the last check before the 0x111 command. Zero when the
  supervisor does not allow motion, when an input is stale, after ``max_control_failures`` failed control cycles in
  a row, when raw points lie in the stop zone the command drives into, or after shutdown; motion passes again when
  the cause is gone. One event per transition (hold / release), not per cycle.
"""
from __future__ import annotations

import enum
import math
from collections.abc import Mapping
from dataclasses import dataclass, field

from .config import positive
from .messages import BaseStatus, BmsState, Event, Severity
from .safety_zone import SafetyGate, StopZone, StopZoneConfig, cloud_points, scan_points

__all__ = ["SafetyConfig", "StopZoneConfig", "InputHealth", "State", "Supervisor", "SafetyGate", "StopZone",
           "cloud_points", "scan_points", "INPUTS"]

SOURCE = "safety"
BASE_SOURCE = "scout"          # the base driver stage's events (drivers/scout/protocol.py)

# input name -> (its timeout's config field, its name in hold reasons)
INPUTS = {"revolutions": ("lidar_stale_s", "lidar"),
          "odometry": ("odometry_stale_s", "odometry"),
          "base_feedback": ("base_feedback_stale_s", "base feedback"),
          "map": ("map_stale_s", "map")}


@dataclass(frozen=True)
class SafetyConfig:
    """The supervisor's and the gate's settings (TOML ``[safety]``, ``[safety.stop_zone]``)."""
    autostart: bool = False               # arm and explore as soon as the warm-up is done (simulator); else wait
    return_to_start: bool = True          # exploration done (or battery low) -> drive back to the start, then done
    fault_blocks_resume: bool = True      # a non-zero 0x211 fault word refuses start/resume until it clears
    battery_return_v: float = 23.0        # pack voltage (0x211) below this -> return to start; 0 = off
    battery_return_soc_pct: float = 25.0  # BMS state of charge (0x361) below this -> return to start; 0 = off
    battery_stop_v: float = 22.0          # below this -> stop where it is (done); 0 = off
    battery_stop_soc_pct: float = 10.0    # below this -> stop where it is (done); 0 = off
    battery_hold_s: float = 5.0           # a low reading must persist this long to count (voltage sags under load)
    lidar_stale_s: float = 0.15           # revolutions arrive at 10 Hz
    odometry_stale_s: float = 0.1         # 0x311 at 50 Hz
    base_feedback_stale_s: float = 0.1    # 0x221 / 0x211 at 50 Hz
    map_stale_s: float = 1.0              # map snapshots, one per revolution
    max_control_failures: int = 20        # planner/DWA failure cycles in a row -> hold zero until a success
    stop_zone: StopZoneConfig = field(default_factory=StopZoneConfig)

    def __post_init__(self) -> None:
        for name in ("lidar_stale_s", "odometry_stale_s", "base_feedback_stale_s", "map_stale_s"):
            positive(name, getattr(self, name))
        for name in ("battery_return_v", "battery_return_soc_pct", "battery_stop_v", "battery_stop_soc_pct",
                     "battery_hold_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be >= 0 (got {value})")
        for stop, ret in (("battery_stop_v", "battery_return_v"), ("battery_stop_soc_pct", "battery_return_soc_pct")):
            if getattr(self, stop) and getattr(self, ret) and getattr(self, stop) > getattr(self, ret):
                raise ValueError(f"{stop} must be <= {ret} (got {getattr(self, stop)} > {getattr(self, ret)})")
        if self.battery_return_soc_pct > 100 or self.battery_stop_soc_pct > 100:
            raise ValueError("battery_*_soc_pct must be <= 100")
        if self.max_control_failures < 1:
            raise ValueError(f"max_control_failures must be >= 1 (got {self.max_control_failures})")


# ---------------------------------------------------------------------------------------------------- input health
class _Input:
    __slots__ = ("timeout_s", "last_s", "count")

    def __init__(self, timeout_s: float) -> None:
        self.timeout_s = timeout_s
        self.last_s = -math.inf
        self.count = 0


class InputHealth:
    """Ages and validity of named inputs. One thread may ``mark`` while another reads: the set of inputs is fixed
    at construction, so marking only rebinds floats and ints."""

    def __init__(self, timeouts: Mapping[str, float], labels: Mapping[str, str] | None = None) -> None:
        for name, t in timeouts.items():
            positive(f"{name} timeout", t)
        self._inputs = {name: _Input(float(t)) for name, t in timeouts.items()}
        self._labels = {name: (labels or {}).get(name, name) for name in timeouts}

    @classmethod
    def from_config(cls, config: SafetyConfig) -> InputHealth:
        return cls({name: getattr(config, key) for name, (key, _) in INPUTS.items()},
                   {name: label for name, (_, label) in INPUTS.items()})

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(self._inputs)

    def label(self, name: str) -> str:
        """The input's name in hold reasons ("lidar" for revolutions)."""
        return self._labels[name]

    def mark(self, name: str, stamp_s: float) -> None:
        """``name`` arrived, stamped ``stamp_s`` (an older stamp than the last one does not age the input)."""
        i = self._inputs[name]
        if stamp_s > i.last_s:
            i.last_s = float(stamp_s)
        i.count += 1

    def age_s(self, name: str, now: float) -> float:
        """Seconds since ``name`` was last marked; inf when never."""
        return now - self._inputs[name].last_s

    def valid(self, name: str, now: float) -> bool:
        return self.age_s(name, now) <= self._inputs[name].timeout_s

    def stale(self, now: float) -> list[str]:
        """The inputs stale now, in construction order."""
        return [name for name in self._inputs if not self.valid(name, now)]

    def all_valid(self, now: float) -> bool:
        return not self.stale(now)

    def table(self, now: float) -> dict[str, dict]:
        """Per input: age (None when never seen: JSON has no inf), timeout, validity, messages counted."""
        out = {}
        for name, i in self._inputs.items():
            age = now - i.last_s
            out[name] = {"age_s": None if math.isinf(age) else round(age, 4), "timeout_s": i.timeout_s,
                         "valid": age <= i.timeout_s, "count": i.count}
        return out


# ---------------------------------------------------------------------------------------------------- supervisor
class State(str, enum.Enum):
    STARTING = "starting"
    ARMED = "armed"
    EXPLORING = "exploring"
    PAUSED = "paused"
    RETURNING = "returning"
    DONE = "done"
    FAULTED = "faulted"


LIVE = (State.STARTING, State.ARMED, State.EXPLORING, State.PAUSED, State.RETURNING)
_PRIOR = "<the state before the pause>"            # a table target: resume where the pause interrupted
GUARDED = ("start", "autostart", "resume")         # triggers refused while the base is not ready to drive
RETARGET = ("battery_return", "exploration_done")  # in paused: the robot will resume into returning

# base event kind -> (the base conditions it sets, the trigger it fires or None)
BASE_EVENTS: dict[str, tuple[dict[str, bool], str | None]] = {
    "can_mode": ({"can_mode": True, "rc": False}, None),
    "mode_lost": ({"can_mode": False}, None),
    "rc_takeover": ({"can_mode": False, "rc": True}, "base_stop"),
    "rc_released": ({"rc": False}, None),           # not a resume: an operator start/resume is required
    "estop": ({"estop": True}, "base_stop"),
    "base_exception": ({"exception": True}, "base_stop"),
    "vehicle_normal": ({"estop": False, "exception": False}, None),   # not a resume either
    "fault": ({"fault": True}, None),
    "fault_cleared": ({"fault": False}, None),
    "bus_reopened": ({"can_mode": False}, None),    # nothing is known until a fresh 0x211 confirms CAN mode
}

OPERATOR_COMMANDS = ("start", "pause", "resume", "stop")


class Supervisor:
    """The mission's state. ``motion_allowed`` is what the gate reads; ``take_events()`` says what changed."""

    def __init__(self, config: SafetyConfig = SafetyConfig(), base_source: str = BASE_SOURCE) -> None:
        self.config = config
        self.base_source = base_source
        S = State
        back = S.RETURNING if config.return_to_start else S.DONE
        # trigger -> {from state: to state}. Anything not listed is ignored (INFO event).
        self._table: dict[str, dict[State, State | str]] = {
            "ready": {S.STARTING: S.ARMED},
            "start": {S.ARMED: S.EXPLORING, S.PAUSED: _PRIOR},
            "autostart": {S.ARMED: S.EXPLORING},
            "resume": {S.PAUSED: _PRIOR},
            "pause": {S.EXPLORING: S.PAUSED, S.RETURNING: S.PAUSED},
            "base_stop": {S.EXPLORING: S.PAUSED, S.RETURNING: S.PAUSED},
            "stop": {s: S.DONE for s in LIVE},
            "exploration_done": {S.EXPLORING: back, S.PAUSED: S.PAUSED if back is S.RETURNING else S.DONE},
            "battery_return": {S.EXPLORING: back, S.PAUSED: S.PAUSED if back is S.RETURNING else S.DONE},
            "battery_stop": {s: S.DONE for s in LIVE},
            "returned": {S.RETURNING: S.DONE},
            "fault": {s: S.FAULTED for s in State if s is not S.FAULTED},
        }
        self._state = S.STARTING
        self._resume_to = S.EXPLORING       # where a resume goes (the state a pause interrupted)
        self.reason = "start-up"            # why the current state was entered
        self.base = {"can_mode": False, "rc": False, "estop": False, "exception": False, "fault": False}
        self.fault_detail = ""
        self.battery_level = "ok"           # ok | return | stop (latched: a pack does not recharge while driving)
        self._below_since: dict[tuple[str, str], float] = {}
        self._autostart_pending = config.autostart
        self._autostart_waiting = False
        self._events: list[Event] = []

    # ------------------------------------------------------------------ read-outs
    @property
    def state(self) -> State:
        return self._state

    @property
    def motion_allowed(self) -> bool:
        return self._state in (State.EXPLORING, State.RETURNING)

    @property
    def returning(self) -> bool:
        return self._state is State.RETURNING

    @property
    def ended(self) -> bool:
        return self._state in (State.DONE, State.FAULTED)

    @property
    def resume_to(self) -> State:
        return self._resume_to

    def base_blocked(self) -> str | None:
        """Why the base may not be driven now, or None."""
        b = self.base
        if b["rc"]:
            return "remote control has the base"
        if b["estop"]:
            return "E-stop active"
        if b["exception"]:
            return "base exception active"
        if b["fault"] and self.config.fault_blocks_resume:
            return f"base fault active ({self.fault_detail})" if self.fault_detail else "base fault active"
        if not b["can_mode"]:
            return "base not in CAN mode"
        return None

    def take_events(self) -> list[Event]:
        out, self._events = self._events, []
        return out

    # ------------------------------------------------------------------ inputs
    def ready(self, now: float) -> None:
        """The warm-up is finished: starting -> armed, and on to exploring when ``autostart``."""
        self._fire("ready", now, "warm-up done")
        self._try_autostart(now)

    def operator(self, command: str, now: float) -> bool:
        """An operator command (start | pause | resume | stop); True when it changed the state."""
        if command not in OPERATOR_COMMANDS:
            self._emit(now, "refused", f"unknown operator command {command!r}")
            return False
        if command == "pause" and self._state is State.ARMED and self._autostart_pending:
            self._cancel_autostart(now, "operator pause")
            return False
        return self._fire(command, now, f"operator {command}")

    def on_event(self, event: Event) -> None:
        """A base driver event (source ``base_source``); others are not the supervisor's."""
        if event.source != self.base_source or event.kind not in BASE_EVENTS:
            return
        sets, trigger = BASE_EVENTS[event.kind]
        self.base.update(sets)
        if event.kind == "fault":
            self.fault_detail = event.detail
        elif event.kind == "fault_cleared":
            self.fault_detail = ""
        if trigger is not None:
            why = f"{event.kind}: {event.detail}" if event.detail else event.kind
            if self._autostart_pending:
                self._cancel_autostart(event.stamp_s, why)
            self._fire(trigger, event.stamp_s, why)
        else:
            self._try_autostart(event.stamp_s)

    def on_battery(self, msg: BaseStatus | BmsState, now: float) -> None:
        """A 0x211 status (pack voltage) or a 0x361 BMS state (state of charge). A reading below a threshold counts
        once it has stayed below for ``battery_hold_s``; readings <= 0 or non-finite are no reading."""
        c = self.config
        if isinstance(msg, BaseStatus):
            quantity, value, unit, ret, stop = "voltage", msg.battery_voltage_v, "V", c.battery_return_v, c.battery_stop_v
        elif isinstance(msg, BmsState):
            quantity, value, unit = "soc", msg.soc_pct, "%"
            ret, stop = c.battery_return_soc_pct, c.battery_stop_soc_pct
        else:
            raise TypeError(f"on_battery takes BaseStatus or BmsState, not {type(msg).__name__}")
        if not (math.isfinite(value) and value > 0):
            return
        held = {}
        for level, threshold in (("stop", stop), ("return", ret)):
            key = (quantity, level)
            if threshold > 0 and value < threshold:
                since = self._below_since.setdefault(key, now)
                held[level] = (now - since >= c.battery_hold_s, threshold)
            else:
                self._below_since.pop(key, None)
        what = f"battery {value:.1f} {unit} below"
        if held.get("stop", (False,))[0] and self.battery_level != "stop":
            self.battery_level = "stop"
            why = f"{what} {held['stop'][1]:.1f} {unit} for {c.battery_hold_s:.1f} s: stopping"
            self._emit(now, "battery_critical", why, Severity.ERROR)
            self._fire("battery_stop", now, why)
        elif held.get("return", (False,))[0] and self.battery_level == "ok":
            self.battery_level = "return"
            then = "returning to start" if c.return_to_start else "stopping (return_to_start is off)"
            why = f"{what} {held['return'][1]:.1f} {unit} for {c.battery_hold_s:.1f} s: {then}"
            self._emit(now, "battery_low", why)
            self._fire("battery_return", now, why)

    def exploration_done(self, now: float, detail: str = "") -> None:
        """The explorer is finished: return to the start (``return_to_start``) or done."""
        self._fire("exploration_done", now, f"exploration done ({detail})" if detail else "exploration done")

    def returned(self, now: float) -> None:
        """The robot is back at the start pose."""
        self._fire("returned", now, "back at the start")

    def fault(self, now: float, detail: str) -> None:
        """Something the runtime cannot recover from: faulted, zero forever."""
        self._fire("fault", now, f"fault: {detail}")

    # ------------------------------------------------------------------ internals
    def _fire(self, trigger: str, now: float, why: str) -> bool:
        old = self._state
        target = self._table[trigger].get(old)
        if target is None:
            self._emit(now, "ignored", f"{trigger} in {old.value}: {why}", Severity.INFO)
            return False
        if trigger in GUARDED:
            blocked = self._blocked(old)
            if blocked is not None:
                self._emit(now, "refused", f"{trigger} refused in {old.value}: {blocked}")
                return False
        if target == _PRIOR:
            target = self._resume_to
        if old is State.PAUSED and target is State.PAUSED and trigger in RETARGET:
            self._resume_to = State.RETURNING
            self._emit(now, "state", f"paused (resumes into returning): {why}", Severity.INFO)
            return True
        if target is State.PAUSED:
            self._resume_to = old
        self._state = target
        self.reason = why
        severity = {State.FAULTED: Severity.ERROR, State.PAUSED: Severity.WARNING}.get(target, Severity.INFO)
        self._emit(now, "state", f"{old.value} -> {target.value}: {why}", severity)
        return True

    def _blocked(self, old: State) -> str | None:
        """Why a start or resume from ``old`` is refused: the base, or (a first start) the battery."""
        blocked = self.base_blocked()
        if blocked is None and old is State.ARMED and self.battery_level != "ok":
            blocked = "battery low"
        return blocked

    def _try_autostart(self, now: float) -> None:
        if not self._autostart_pending or self._state is not State.ARMED:
            return
        blocked = self._blocked(State.ARMED)
        if blocked is not None:
            if not self._autostart_waiting:
                self._autostart_waiting = True
                self._emit(now, "autostart_waiting", f"autostart waits: {blocked}", Severity.INFO)
            return
        self._autostart_pending = False
        self._fire("autostart", now, "autostart")

    def _cancel_autostart(self, now: float, why: str) -> None:
        self._autostart_pending = False
        self._emit(now, "autostart_cancelled", f"autostart cancelled ({why}); an operator start is required")

    def _emit(self, now: float, kind: str, detail: str, severity: Severity = Severity.WARNING) -> None:
        self._events.append(Event(now, SOURCE, kind, detail, severity))
