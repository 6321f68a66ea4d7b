"""Composition root: settings -> drivers + stages, and the loop that steps them.

``Runtime`` wires the robot-side pieces: VLP-16 payloads (any PacketSource: UDP on the robot, an in-process queue
in the lock-step simulator, a capture in replay) or planar scans (the simulator's ``scan2d`` mode), the Scout
base over any python-can bus, and the ``Autonomy`` decision loop. ``step(now)`` polls every input without
blocking, updates, and commands the base; the caller owns time: ``run_paced`` drives it on a real (or scaled)
clock, the lock-step simulator calls it after each simulated tick.
"""
from __future__ import annotations

import time
from collections import Counter, defaultdict
from dataclasses import dataclass, field
from typing import Callable, Literal, Protocol

import can

from drivers.scout.bus import BusStepper
from drivers.scout.protocol import ScoutDriverStage
from drivers.vlp16.pipeline import Vlp16FrontEnd
from drivers.vlp16.sources import PacketSource

from .autonomy import Autonomy
from .clock import Clock, RateKeeper
from .control.controller import DwaController
from .explore.base import make_explorer
from .mapping.stage import MapStage
from .messages import Event, MotionState, PlanarScan, Pose2D
from .planning.astar import AStarPlanner
from .settings import Settings

Localization = Literal["odometry", "external"]


class ScanSource(Protocol):
    """Planar scans ready now (the simulator's scan2d mode); the runtime never waits on it."""

    def read(self) -> list[PlanarScan]: ...


@dataclass
class StageTimes:
    """Wall time spent per stage (perf_counter; profiling only, never control)."""
    total_s: dict[str, float] = field(default_factory=lambda: defaultdict(float))
    calls: Counter = field(default_factory=Counter)

    def add(self, name: str, seconds: float) -> None:
        self.total_s[name] += seconds
        self.calls[name] += 1

    def table(self) -> dict[str, dict[str, float]]:
        return {k: {"calls": self.calls[k], "total_s": round(v, 4),
                    "mean_ms": round(1e3 * v / max(1, self.calls[k]), 4)} for k, v in sorted(self.total_s.items())}


class Runtime:
    def __init__(self, settings: Settings, bus: can.BusABC, explorer: str, *, packets: PacketSource | None = None,
                 scans: ScanSource | None = None, localization: Localization = "odometry", seed: int = 0) -> None:
        if (packets is None) == (scans is None):
            raise ValueError("give exactly one of packets (VLP-16 payloads) or scans (planar)")
        self.settings = settings
        self.localization = localization
        self.packets, self.scans = packets, scans
        self.front = Vlp16FrontEnd(settings.lidar) if packets is not None else None
        self.base = ScoutDriverStage(settings.base, settings.robot)
        self.stepper = BusStepper(bus, self.base)
        map_stage = MapStage(settings.mapping, settings.robot)
        self.autonomy = Autonomy(map_stage, make_explorer(explorer, settings.explore, seed),
                                 AStarPlanner(settings.planner), DwaController(settings.robot, settings.controller),
                                 settings.autonomy)
        self.velocity = (0.0, 0.0)
        self.times = StageTimes()
        self.events: list[Event] = []
        self.revolutions = 0
        self._control_period_s = settings.controller.control_period_s
        self._next_control_s = -1.0

    @property
    def done(self):
        return self.autonomy.done

    def add_pose(self, pose: Pose2D) -> None:
        """An externally supplied pose in ``odom`` (``localization="external"``: the simulator's truth ablation)."""
        self.autonomy.add_pose(pose)

    def step(self, now: float) -> None:
        t0 = time.perf_counter()
        out = self.stepper.step(now)
        for msg in out.messages:
            if isinstance(msg, Pose2D) and self.localization == "odometry":
                self.autonomy.add_pose(msg)
            elif isinstance(msg, MotionState):
                self.velocity = (msg.v_mps, msg.omega_radps)
        self.events += out.events
        t1 = time.perf_counter()
        self.times.add("can", t1 - t0)
        for scan in self._scans():
            t2 = time.perf_counter()
            self.autonomy.add_scan(scan, now)
            self.times.add("map_and_decide", time.perf_counter() - t2)
        if now >= self._next_control_s:
            t3 = time.perf_counter()
            self._next_control_s = max(self._next_control_s + self._control_period_s, now)
            cmd = self.autonomy.control(now, self.velocity)
            if self.autonomy.done is not None:
                self.events += self.base.set_command(0.0, 0.0, now)
                self.base.stop(now)
            else:
                self.events += self.base.set_command(cmd.v_mps, cmd.omega_radps, now)
            self.times.add("control", time.perf_counter() - t3)
        self.events += self.autonomy.take_events()

    def _scans(self) -> list:
        t0 = time.perf_counter()
        if self.front is not None:
            packets = self.packets.read(100_000, 0.0)
            revs = self.front.step(packets) if packets else []
            self.events += self.front.take_events()
            self.times.add("lidar", time.perf_counter() - t0)
            self.revolutions += len(revs)
            return [r for r in revs if not r.partial_start]
        scans = self.scans.read()
        self.revolutions += len(scans)
        return scans

    def shutdown(self, now: float) -> None:
        """Zero velocity to the base and give the bus back its quiet."""
        self.stepper.shutdown(now)


def run_paced(runtime: Runtime, clock: Clock, rate_hz: float, until: Callable[[float], bool]) -> RateKeeper:
    """Step ``runtime`` at ``rate_hz`` on ``clock`` until ``until(now)`` is true; returns the rate keeper's lag
    statistics. This is the only loop that sleeps."""
    keeper = RateKeeper(rate_hz, clock)
    while True:
        now = clock.now()
        if until(now):
            break
        runtime.step(now)
        keeper.keep_time()
    runtime.shutdown(clock.now())
    return keeper
