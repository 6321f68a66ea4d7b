"""Composition root: settings -> drivers + stages, and the tick that steps them.

``Runtime`` wires the robot-side pieces: a lidar input (runtime/inputs.py: decoded inline from any PacketSource,
or by the ``LidarIngest`` thread on the robot, or planar scans in the simulator's ``scan2d`` mode), the Scout base
through its one driver (drivers/scout/driver.py: stepped in lock-step and replay, threaded on the robot), the
``Autonomy`` decision loop, and the safety layer (runtime/safety.py): input health, the supervisor's state
machine and the gate that the driver asks before every 0x111.

One ``step(now)`` reads inputs, decides and sends: the base's frames and the lidar's scans are taken, the map is
updated and the explorer asked, DWA runs when its 20 Hz slot is due and the supervisor lets the command through or
not. Stepped (lock-step, replay), the driver's 50 Hz slot is ticked at the end of the same step, so the command
decided at t goes out at t; what that send returns reaches the supervisor there too. Threaded (the robot), the
driver's own 50 Hz slot sends it 0-20 ms later. The caller owns time: ``LiveRun`` (runtime/live.py) drives it on a real (or
scaled) clock, the lock-step simulator calls it after each simulated tick, replay on the capture's clock. Events go to ``event_sink`` and to a bounded buffer, never to a list that grows for hours.
"""
from __future__ import annotations

import collections
import time
from collections import Counter, defaultdict
from dataclasses import dataclass, field
from typing import Callable, Literal

import can

from drivers.scout.driver import ScoutBaseDriver
from drivers.vlp16.pipeline import Vlp16FrontEnd
from drivers.vlp16.sources import PacketSource

from .autonomy import Autonomy
from .control.controller import DwaController
from .explore.base import Explorer, make_explorer, resolve
from .inputs import InlineLidar, ScanInput, ScanSource
from .mapping.stage import MapStage
from .messages import BaseStatus, BmsState, Event, MotionState, PlanarScan, Pose2D, Severity
from .planning.astar import AStarPlanner
from .safety import InputHealth, SafetyGate, Supervisor
from .safety_zone import cloud_points
from .settings import Settings

Localization = Literal["odometry", "external"]
BUDGETS_MS = {"dqn": ("learned decision", 2.0), "rescue": ("frontier rescue", 10.0)}
RECENT_EVENTS = 2_000


@dataclass
class StageTimes:
    """Wall time spent per stage (perf_counter; profiling only, never control)."""
    total_s: dict[str, float] = field(default_factory=lambda: defaultdict(float))
    calls: Counter = field(default_factory=Counter)
    max_s: dict[str, float] = field(default_factory=lambda: defaultdict(float))

    def add(self, name: str, seconds: float) -> None:
        self.total_s[name] += seconds
        self.calls[name] += 1
        if seconds > self.max_s[name]:
            self.max_s[name] = seconds

    def table(self) -> dict[str, dict[str, float]]:
        return {k: {"calls": self.calls[k], "total_s": round(v, 4),
                    "mean_ms": round(1e3 * v / max(1, self.calls[k]), 4),
                    "max_ms": round(1e3 * self.max_s[k], 3)} for k, v in sorted(self.total_s.items())}


class Runtime:
    def __init__(self, settings: Settings, bus: can.BusABC | None, explorer: str | Explorer, *,
                 packets: PacketSource | None = None, scans: ScanSource | None = None, lidar=None,
                 driver: ScoutBaseDriver | None = None, localization: Localization = "odometry", seed: int = 0,
                 event_sink: Callable[[Event], None] | None = None) -> None:
        """``bus`` (an open python-can bus, driven stepped) or ``driver`` (a ``ScoutBaseDriver`` the caller
        runs threaded); ``packets``, ``scans`` or ``lidar`` (an input of runtime/inputs.py)."""
        if sum(x is not None for x in (packets, scans, lidar)) != 1:
            raise ValueError("give exactly one of packets (VLP-16 payloads), scans (planar) or lidar (an input)")
        if (bus is None) == (driver is None):
            raise ValueError("give exactly one of bus (stepped) or driver (threaded)")
        self.settings = settings
        self.localization = localization
        self.event_sink = event_sink
        self.events: collections.deque[Event] = collections.deque(maxlen=RECENT_EVENTS)
        self.event_counts: Counter[str] = Counter()
        self.health = InputHealth.from_config(settings.safety)
        self.supervisor = Supervisor(settings.safety)
        self.gate = SafetyGate(settings.safety, settings.robot)
        if lidar is None:
            lidar = (InlineLidar(packets, Vlp16FrontEnd(settings.lidar)) if packets is not None
                     else ScanInput(scans))
        if getattr(lidar, "on_scan", None) is None:
            lidar.on_scan = self._mark_scan
        self.lidar = lidar
        self.stepped = driver is None
        self.driver = driver or ScoutBaseDriver(settings.base, settings.robot, bus=bus,
                                                interlock=self.interlock).open()
        self.base = self.driver.stage
        map_stage = MapStage(settings.mapping, settings.robot)
        self._pending: list[Event] = []     # construction events, emitted stamped at the first step
        chooser = self._explorer(explorer, seed) if isinstance(explorer, str) else explorer
        self.autonomy = Autonomy(map_stage, chooser, AStarPlanner(settings.planner),
                                 DwaController(settings.robot, settings.controller), settings.autonomy)
        self.velocity = (0.0, 0.0)
        self.times = StageTimes()
        self._control_period_s = settings.controller.control_period_s
        self._next_control_s = -1.0
        self._decisions_seen = 0
        self._started = False
        self._shut_down = False

    def _explorer(self, name: str, seed: int) -> Explorer:
        chooser, events = explorer_or_frontier(name, self.settings, seed)
        self._pending += events
        return chooser

    # ------------------------------------------------------------------ state
    @property
    def done(self):
        """The explorer's Done (the simulator's end of an exploration run)."""
        return self.autonomy.done

    @property
    def ended(self) -> bool:
        """The supervisor's run is over (done after the return, or faulted): ``hexplore run`` ends here."""
        return self.supervisor.ended

    @property
    def revolutions(self) -> int:
        return int(self.lidar.stats.get("revolutions", 0))

    def interlock(self, now: float, target_v_mps: float) -> str | None:
        """The safety gate, asked by the driver before every 0x111 (from its own thread on the robot)."""
        return self.gate.check(now, self.health, self.supervisor, target_v_mps)

    def add_pose(self, pose: Pose2D) -> None:
        """An externally supplied pose in ``odom`` (``localization="external"``: the simulator's truth ablation)."""
        self.autonomy.add_pose(pose)
        self.health.mark("odometry", pose.stamp_s)

    def operator(self, command: str, now: float) -> None:
        """An operator's start / pause / resume / stop (a signal on the robot, a remote command later)."""
        self.supervisor.operator(command, now)
        self._after_supervisor(now)

    # ------------------------------------------------------------------ the tick
    def step(self, now: float) -> None:
        if not self._started:
            self._started = True
            for e in self._pending:
                self._emit(Event(now, e.source, e.kind, e.detail, e.severity))
            self._pending.clear()
            self.supervisor.ready(now)
        t0 = time.perf_counter()
        if self.stepped:
            out = self.driver.receive(now)
            self._base_inputs(out.messages + out.events, now)
        else:
            self._base_inputs(self.driver.drain(), now)
        can_s = time.perf_counter() - t0
        for scan in self.lidar.take():
            t1 = time.perf_counter()
            if isinstance(scan, PlanarScan):
                self.gate.update_scan(scan, self.settings.lidar.mount.z_m, now)
            else:
                self.gate.update_points(cloud_points(scan.points), now)
            self.autonomy.add_scan(scan, now)
            if self.autonomy.snapshot is not None:
                self.health.mark("map", now)
            self.times.add("map_and_decide", time.perf_counter() - t1)
        self._emit_all(self.lidar.take_events())
        self._budget_events()
        self._after_supervisor(now)
        if now >= self._next_control_s:
            t2 = time.perf_counter()
            self._next_control_s = max(self._next_control_s + self._control_period_s, now)
            self._control(now)
            self.times.add("control", time.perf_counter() - t2)
        if self.stepped:                   # the command decided above goes out in this step
            t3 = time.perf_counter()
            out = self.driver.send_due(now)
            self._base_inputs(out.messages + out.events, now)
            can_s += time.perf_counter() - t3
        self.times.add("can", can_s)
        self._emit_all(self.autonomy.take_events())
        self._emit_all(self.supervisor.take_events())
        self._emit_all(self.gate.take_events())

    def _base_inputs(self, items: list, now: float) -> None:
        for msg in items:
            if isinstance(msg, Event):
                self.supervisor.on_event(msg)
                self._emit(msg)
            elif isinstance(msg, Pose2D):
                self.health.mark("odometry", msg.stamp_s)
                if self.localization == "odometry":
                    self.autonomy.add_pose(msg)
            elif isinstance(msg, MotionState):
                self.health.mark("base_feedback", msg.stamp_s)
                self.velocity = (msg.v_mps, msg.omega_radps)
            elif isinstance(msg, (BaseStatus, BmsState)):
                self.supervisor.on_battery(msg, now)

    def _after_supervisor(self, now: float) -> None:
        """Exploration done, or the battery low: drive back to the start; back there: done."""
        sup, auto = self.supervisor, self.autonomy
        if auto.done is not None and sup.state.value == "exploring":
            sup.exploration_done(now)
        if sup.returning and not auto.returning:
            auto.start_return(now)
        if auto.returning and auto.returned and sup.returning:
            sup.returned(now)

    def _control(self, now: float) -> None:
        if self.supervisor.motion_allowed:
            cmd = self.autonomy.control(now, self.velocity)
            self.gate.note_control(self.autonomy.last_control_ok)
        else:
            cmd = None
        if cmd is None or self.supervisor.ended:
            self.driver.command(0.0, 0.0, now)
            if self.supervisor.ended:
                self.driver.stop_motion(now)
            return
        self._emit_all(self.driver.command(cmd.v_mps, cmd.omega_radps, now))

    def _budget_events(self) -> None:
        decisions = self.autonomy.decisions
        total = self.autonomy.decisions_made
        new = min(total - self._decisions_seen, len(decisions))      # usually 0: nothing to look at, nothing copied
        for d in (decisions[-k] for k in range(new, 0, -1)):
            budget = BUDGETS_MS.get(d.source) or (BUDGETS_MS["rescue"] if d.source == "frontier" else None)
            if budget is not None and d.ms > budget[1]:
                self._emit(Event(d.stamp_s, "autonomy", "budget_overrun",
                                 f"{budget[0]} {budget[1]:.0f} ms budget: {d.ms:.2f} ms", Severity.WARNING))
        self._decisions_seen = total

    # ------------------------------------------------------------------ events
    def _mark_scan(self, stamp_s: float) -> None:
        self.health.mark("revolutions", stamp_s)

    def _emit(self, event: Event) -> None:
        self.events.append(event)
        self.event_counts[event.kind] += 1
        if self.event_sink is not None:
            self.event_sink(event)

    def _emit_all(self, events: list[Event]) -> None:
        for e in events:
            self._emit(e)

    def shutdown(self, now: float) -> None:
        """Zero velocity to the base and give the bus back its quiet (idempotent)."""
        if self._shut_down:
            return
        self._shut_down = True
        self.gate.shutdown(now)
        self.driver.close()
        close = getattr(self.lidar, "close", None)
        if close is not None:
            close()


def explorer_or_frontier(name: str, settings: Settings, seed: int) -> tuple[Explorer, list[Event]]:
    """The named explorer; one whose model is missing or corrupt (``dqn`` raises ``ModelRefused``, a broken file may
    raise anything) is replaced by ``frontier`` with a ``model_refused`` event, never a crash. An unknown name is
    still the caller's error (``resolve`` raises)."""
    resolve(name)
    try:
        return make_explorer(name, settings.explore, seed), []
    except Exception as exc:
        detail = f"{name} cannot load its model ({' '.join(str(exc).split())}); running frontier only"
        return make_explorer("frontier", settings.explore, seed), [Event(0.0, "runtime", "model_refused", detail,
                                                                          Severity.ERROR)]
