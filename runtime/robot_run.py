"""``hexplore run`` behind its flags: settings + overrides, the explorer (frontier-only, with an event, when the
model cannot be used), warm-up before arming, the sockets, the live loops, then the outputs.

The endpoints come from the config (``[lidar]`` bind_address/data_port, ``[base.bus]``); the flags override them.
Nothing listens on all interfaces unless the config says so (configs/robot.toml names the robot's addresses).
"""
from __future__ import annotations

import dataclasses
import json
import math
import time
from dataclasses import dataclass
from pathlib import Path

from .clock import MonotonicClock
from .messages import Event
from .settings import Settings, load_settings

FOREIGN_TABLES = ("sim", "replay")      # other tools' tables a runtime config may carry


@dataclass(frozen=True)
class RunRequest:
    config: Path
    explorer: str = "hybrid"
    model: Path | None = None
    lidar_port: int | None = None
    can_port: int | None = None
    can_group: str | None = None
    max_s: float | None = None
    record: Path | None = None
    out: Path = Path("out/run")
    seed: int = 0
    linger: bool = False


def resolve_settings(request: RunRequest) -> Settings:
    settings, _ = load_settings(request.config, foreign=FOREIGN_TABLES)
    lidar, bus = settings.lidar, settings.base.bus
    if request.lidar_port is not None:
        lidar = dataclasses.replace(lidar, data_port=request.lidar_port)
    if request.can_port is not None or request.can_group is not None:
        if bus.interface != "udp_multicast":
            raise ValueError(f"--can-port/--can-group apply to a udp_multicast bus; {request.config.name} "
                             f"configures {bus.interface} {bus.channel}")
        bus = dataclasses.replace(bus, port=request.can_port or bus.port, channel=request.can_group or bus.channel)
    settings = dataclasses.replace(settings, lidar=lidar, base=dataclasses.replace(settings.base, bus=bus))
    if request.model is not None:
        policy = dataclasses.replace(settings.explore.policy, model_path=str(Path(request.model).resolve()))
        settings = dataclasses.replace(settings, explore=dataclasses.replace(settings.explore, policy=policy))
    return settings


def choose_explorer(name: str, settings: Settings, seed: int) -> tuple[object, list[Event]]:
    """The explorer, built once (frontier with a ``model_refused`` event when its model is unusable); an unknown
    name is the user's error, in one line."""
    from .app import explorer_or_frontier
    try:
        return explorer_or_frontier(name, settings, seed)
    except ValueError as exc:                    # UnknownExplorer
        raise ValueError(f"explorer {name!r}: {' '.join(str(exc).split())}") from None


class EventLog:
    """events.jsonl, one line per event as it happens (``t``, ``source``, ``kind``, ``detail``, ``severity``),
    flushed at most once a second; a write error is counted, never raised (the robot keeps running)."""

    def __init__(self, path: Path, flush_period_s: float = 1.0) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self._fh = open(path, "w", encoding="utf-8")
        self._period = flush_period_s
        self._last_flush = time.monotonic()
        self.written = 0
        self.errors = 0

    def __call__(self, e: Event) -> None:
        if self._fh is None:
            return
        try:
            self._fh.write(json.dumps(event_json(e)) + "\n")
            self.written += 1
            if time.monotonic() - self._last_flush > self._period:
                self._fh.flush()
                self._last_flush = time.monotonic()
        except (OSError, ValueError):
            self.errors += 1

    def close(self) -> None:
        if self._fh is not None:
            try:
                self._fh.close()
            except OSError:
                self.errors += 1
            self._fh = None


def event_json(e: Event) -> dict:
    t = e.stamp_s if math.isfinite(e.stamp_s) else None
    return {"t": None if t is None else round(t, 6), "source": e.source, "kind": e.kind, "detail": e.detail,
            "severity": e.severity.name.lower()}


def robot_run(request: RunRequest) -> dict:
    """The whole run; returns the summary (also written to ``--out``)."""
    from drivers.scout.bus import open_bus
    from drivers.vlp16.sources import UdpSource

    from .live import LiveRun, install_signals
    from .run_report import write_outputs
    from .telemetry import attach as attach_telemetry
    from .service import ServiceWatchdog
    from .warmup import LateCompiles, release_compiler_pages, warm_up, warm_up_in_child

    settings = resolve_settings(request)
    explorer, early_events = choose_explorer(request.explorer, settings, request.seed)
    warmed = "frontier" if early_events else request.explorer
    t0 = time.perf_counter()
    child_failed = warm_up_in_child(warmed, settings)        # a cold cache is compiled there, not in this process
    if child_failed is not None:
        early_events = [*early_events, Event(0.0, "runtime", "warmup_child_failed", child_failed)]
    release_compiler_pages()                                 # LLVM's text, touched at import
    warm_up(warmed, settings)                                # loads what the child compiled
    release_compiler_pages()                                 # ... and by the loads; the loops never run it
    warm_s = time.perf_counter() - t0
    clock = MonotonicClock()
    late_compiles = LateCompiles(clock)
    out = Path(request.out)
    log = EventLog(out / "events.jsonl")
    recorder = _recorder(request, settings, clock)
    sink = log if recorder is None else _tee(log, recorder.event)
    lidar_cfg = settings.lidar
    udp = UdpSource(lidar_cfg.bind_address, lidar_cfg.data_port, lidar_cfg.position_port, lidar_cfg.rcvbuf_bytes,
                    clock=clock)
    if recorder is None:
        bus_factory = lambda: open_bus(settings.base.bus)              # noqa: E731 - reopened after bus errors
    else:
        from .recording import RecordingCanBus
        bus_factory = lambda: RecordingCanBus(open_bus(settings.base.bus), recorder)   # noqa: E731
    wall0 = time.perf_counter()
    telemetry = None
    try:
        run = LiveRun(settings, explorer, clock, bus_factory=bus_factory, packets=udp, seed=request.seed,
                      event_sink=sink, on_packet=None if recorder is None else recorder.lidar, max_s=request.max_s,
                      linger=request.linger)
        run.event_sources.append(late_compiles.take_events)
        if recorder is not None:
            run.event_sources.append(recorder.take_events)
        telemetry = attach_telemetry(run, settings.telemetry)          # [telemetry]: None when off
        for e in early_events:
            run.runtime._emit(dataclasses.replace(e, stamp_s=clock.now()))
        run.observers.append(watchdog := ServiceWatchdog.from_environ())     # systemd READY/WATCHDOG/STATUS
        restore = install_signals(run)
        try:
            result = run.run()
        finally:
            restore()
            watchdog.stopping()
        summary = write_outputs(out, run, result, request, warm_s=warm_s, wall_s=time.perf_counter() - wall0)
    finally:
        late_compiles.close()
        if telemetry is not None:
            telemetry.close()
        udp.close()
        if recorder is not None:
            recorder.close()
        log.close()
    return summary


def _tee(a, b):
    def sink(e: Event) -> None:
        a(e)
        b(e)
    return sink


def _recorder(request: RunRequest, settings: Settings, clock):
    """``--record DIR``: lidar pcap + CAN candump (both directions), events, the resolved config and the model's
    hash (runtime/recording.py). Files are stamped on the wall clock's epoch + the run's monotonic clock."""
    if request.record is None:
        return None
    from .recording import RecordError, RunRecorder
    model = settings.explore.policy.model_path or None
    if model is None and request.explorer in ("dqn", "hybrid"):
        from .policy.session import DEFAULT_MODEL
        model = str(DEFAULT_MODEL)
    try:
        return RunRecorder(request.record, clock=clock, settings=settings, explorer=request.explorer,
                           seed=request.seed, model_path=model, epoch_s=time.time() - clock.now())
    except RecordError as exc:
        raise ValueError(str(exc)) from None
