"""The live run: the loops of ``hexplore run`` on the robot and of the realtime simulator, one code path.

Three loops, each counting its own lag and step time:

* the lidar ingest thread (runtime/inputs.py ``LidarIngest``): drains the UDP socket, decodes, assembles
  revolutions, queues them (bounded);
* the CAN I/O thread (drivers/scout/driver.py ``ScoutBaseDriver``): stamps feedback on arrival, sends 0x111 at
  50 Hz with the latest command, asking the safety gate before every frame;
* the main tick on the caller's thread, paced by a ``RateKeeper``: ``Runtime.step`` (map update per revolution,
  explorer decisions, A*, DWA at 20 Hz, the supervisor).

The slow stages (A*, rescue) run inline in the tick: their numba kernels release the GIL, so the CAN thread's
50 Hz holds while they run, and a tick that overruns only delays the next decision, never a 0x111 (the driver
sends the latest command; if the tick stops for longer than the inputs' staleness limits, the gate holds zero).

``LiveRun.run(until)`` ends on the supervisor's end (done after the return, or faulted), ``max_s``, a stop
request (SIGTERM/SIGINT in ``hexplore run``), a crashed loop, or the caller's ``until(now)``; it always shuts down:
zero to the base, threads joined. ``request_stop`` and ``operator`` are safe to call from a signal handler.
"""
from __future__ import annotations

import collections
import os
import threading
from dataclasses import dataclass, field
from typing import Callable

from drivers.scout.driver import ScoutBaseDriver
from drivers.vlp16.pipeline import Vlp16FrontEnd

from .app import Runtime
from .clock import Clock, RateKeeper
from .explore.base import Explorer
from .inputs import LidarIngest, ScanInput
from .messages import Event, Severity
from .settings import Settings


def rss_mb() -> dict:
    """This process's resident set now and its peak (VmRSS, VmHWM), in MB; {} where /proc is absent."""
    out = {}
    try:
        with open(f"/proc/{os.getpid()}/status") as fh:
            for line in fh:
                if line.startswith(("VmRSS:", "VmHWM:")):
                    key, value = line.split(":", 1)
                    out["rss_mb" if key == "VmRSS" else "peak_rss_mb"] = round(int(value.split()[0]) / 1024, 1)
    except OSError:
        pass
    return out


@dataclass
class LiveResult:
    end_reason: str
    started_s: float
    ended_s: float
    keeper: dict
    memory: list = field(default_factory=list)      # (t_s, rss_mb) every memory_period_s
    phases: dict = field(default_factory=dict)      # supervisor state -> first time entered


class LiveRun:
    def __init__(self, settings: Settings, explorer: str | Explorer, clock: Clock, *, bus_factory,
                 packets=None, scans=None, localization: str = "odometry", seed: int = 0,
                 event_sink: Callable[[Event], None] | None = None, on_packet=None, loop_hz: float = 100.0,
                 max_s: float | None = None, memory_period_s: float = 10.0, before_step=None,
                 linger: bool = False) -> None:
        """``linger``: after the supervisor's end keep the loops running (stationary, mapping) until ``max_s`` or a
        stop request, e.g. to keep a parked robot's map and telemetry up."""
        self.clock = clock
        self.linger = linger
        self.loop_hz = loop_hz
        self.max_s = max_s
        self.memory_period_s = memory_period_s
        self.before_step = before_step              # e.g. the realtime simulator's truth poses
        if packets is not None:
            self.lidar = LidarIngest(packets, Vlp16FrontEnd(settings.lidar), on_packet=on_packet)
        else:
            self.lidar = ScanInput(scans)
        self.driver = ScoutBaseDriver(settings.base, settings.robot, clock=clock, bus_factory=bus_factory)
        self.runtime = Runtime(settings, None, explorer, lidar=self.lidar, driver=self.driver,
                               localization=localization, seed=seed, event_sink=event_sink)
        self.driver.stage.interlock = self.runtime.interlock
        self.event_sources: list[Callable[[], list[Event]]] = []     # e.g. the recorder's own events
        # called after every tick with (now, this run): telemetry, the systemd watchdog. Each must be cheap and must
        # not block (a slow consumer drops, it never stalls the tick); an exception ends that observer, with an event
        self.observers: list[Callable[[float, "LiveRun"], None]] = []
        self._stop_reason: str | None = None
        self._operator: collections.deque[str] = collections.deque(maxlen=16)

    # --- from other threads / signal handlers -------------------------------------------------------------
    def request_stop(self, reason: str = "signal") -> None:
        if self._stop_reason is None:
            self._stop_reason = reason

    def operator(self, command: str) -> None:
        self._operator.append(command)

    # --- the run ------------------------------------------------------------------------------------------
    def run(self, until: Callable[[float], bool] | None = None) -> LiveResult:
        rt = self.runtime
        self.driver.start()                         # opens the bus: a wrong interface fails here, loudly
        if isinstance(self.lidar, LidarIngest):
            self.lidar.start()
        start = self.clock.now()
        keeper = RateKeeper(self.loop_hz, self.clock)
        memory, phases = [], {}
        next_mem = start
        reason = "until"
        try:
            while True:
                now = self.clock.now()
                while self._operator:
                    rt.operator(self._operator.popleft(), now)
                if self.before_step is not None:
                    self.before_step(now)
                rt.step(now)
                for source in self.event_sources:
                    for e in source():
                        rt._emit(e)
                self._observe(self.clock.now())        # after the tick: a long step must not look instant
                phases.setdefault(rt.supervisor.state.value, round(now - start, 3))
                if now >= next_mem:
                    memory.append((round(now - start, 1), rss_mb().get("rss_mb")))
                    next_mem += self.memory_period_s
                stop = self._why_stop(now, start, until)
                if stop is not None:
                    reason = stop
                    break
                keeper.keep_time()
        finally:
            rt.shutdown(self.clock.now())
        s = keeper.stats
        return LiveResult(reason, start, self.clock.now(), {
            "rate_hz": self.loop_hz, "frames": s.frames, "lagged_frames": s.lagged_frames, "overruns": s.overruns,
            "max_lag_ms": round(1e3 * s.max_lag_s, 3),
            "mean_lag_ms": round(1e3 * s.total_lag_s / s.lagged_frames, 3) if s.lagged_frames else 0.0},
            memory, phases)

    def _observe(self, now: float) -> None:
        for observer in list(self.observers):
            try:
                observer(now, self)
            except Exception as exc:           # a broken observer must not stop the robot
                self.observers.remove(observer)
                self.runtime._emit(Event(now, "runtime", "observer_failed", f"{observer!r}: {type(exc).__name__}: "
                                         f"{exc}", Severity.ERROR))

    def _why_stop(self, now: float, start: float, until) -> str | None:
        rt = self.runtime
        if self._stop_reason is not None:
            return self._stop_reason
        if rt.ended and not self.linger:
            return rt.supervisor.state.value          # "done" or "faulted"
        if self.max_s is not None and now - start >= self.max_s:
            return rt.supervisor.state.value if rt.ended else "max_s"
        for name, part in (("can", self.driver), ("lidar", self.lidar)):
            if getattr(part, "error", None) is not None:
                rt._emit(Event(now, "runtime", "loop_crashed", f"{name}: {part.error!r}", Severity.ERROR))
                return f"{name}_crashed"
        if until is not None and until(now):
            return "until"
        return None


def install_signals(run: LiveRun) -> Callable[[], None]:
    """SIGTERM/SIGINT -> a clean stop; SIGUSR1 -> operator start (or resume); SIGUSR2 -> operator pause.
    Returns the function that restores the previous handlers (main thread only)."""
    import signal
    if threading.current_thread() is not threading.main_thread():
        return lambda: None
    previous = {}
    actions = {signal.SIGTERM: lambda: run.request_stop("sigterm"), signal.SIGINT: lambda: run.request_stop("sigint"),
               signal.SIGUSR1: lambda: run.operator("start" if run.runtime.supervisor.state.value == "armed"
                                                    else "resume"),
               signal.SIGUSR2: lambda: run.operator("pause")}
    for sig, action in actions.items():
        previous[sig] = signal.signal(sig, lambda _s, _f, a=action: a())

    def restore() -> None:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return restore
