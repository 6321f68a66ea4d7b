"""The Scout-Mini driver: the one object that owns the python-can bus, around the pure ``ScoutDriverStage``.

Two ways to drive it, the same code either way:

* **threaded** (the robot, the realtime simulator): ``start()`` runs one I/O thread that blocks in ``recv``
  until the next command slot (each frame is stamped with its arrival on the injected clock: the kernel's receive
  time, which SocketCAN and udp_multicast put in ``msg.timestamp``, carried over from the realtime clock, so a
  late wake-up of this thread does not make odometry late), ticks the stage at ``command_rate_hz`` and sends what it returns. Messages and events go to
  ``sink`` (from the I/O thread) or to a bounded buffer that ``drain()`` empties.
* **stepped** (lock-step simulator, replay): the caller owns time; ``receive(now)`` polls the bus without
  blocking and returns what arrived, ``send_due(now)`` ticks the stage and sends. A tick reads inputs, decides
  and sends: the app calls ``receive``, runs control, sets the command, then ``send_due``.

A bus error (CanOperationError, ENOBUFS, any OSError, a bus-off error frame) is an event either way: the bus is
shut, reopened after a backoff that doubles up to ``reopen_backoff_max_s`` (on the injected clock, so a stepped
run never sleeps), and the stage re-enters CAN mode. Every 0x111 that reaches the bus is timed
(``command_intervals``). ``close()`` sends zero before shutting the bus.
"""
from __future__ import annotations

import collections
import os
import threading
import time
from typing import Callable

import can

from runtime.clock import Clock, MonotonicClock
from runtime.messages import Event, Severity
from runtime.robot import RobotGeometry

from . import codec as c
from .config import BaseConfig
from .intervals import IntervalHistogram
from .protocol import SOURCE, Rx, ScoutDriverStage, StepOutput

BUS_ERRORS = (can.CanError, OSError)    # CanOperationError, ENOBUFS (OSError 105), bus-off surface as these
CAN_ERR_BUSOFF = 0x40                   # linux/can/error.h: error-frame class bit for bus-off


def is_bus_off(msg: can.Message) -> bool:
    return bool(msg.is_error_frame and msg.arbitration_id & CAN_ERR_BUSOFF)


class SlotLag:
    """The I/O thread's lag: slots served late (> 10 % of a period), overruns (> a whole period), the worst."""

    def __init__(self) -> None:
        self.slots = self.lagged = self.overruns = 0
        self.max_lag_s = 0.0

    def note(self, lag_s: float, period_s: float) -> None:
        self.slots += 1
        self.lagged += lag_s > 0.1 * period_s
        self.overruns += lag_s > period_s
        self.max_lag_s = max(self.max_lag_s, lag_s)

    def summary(self) -> dict:
        return {"slots": self.slots, "lagged": self.lagged, "overruns": self.overruns,
                "max_lag_ms": round(1e3 * self.max_lag_s, 3)}


def open_bus_factory(config: BaseConfig) -> Callable[[], can.BusABC]:
    from .bus import open_bus
    return lambda: open_bus(config.bus)


class ScoutBaseDriver:
    def __init__(self, config: BaseConfig = BaseConfig(), geometry: RobotGeometry = RobotGeometry(),
                 clock: Clock | None = None, bus_factory: Callable[[], can.BusABC] | None = None,
                 sink: Callable[[object], None] | None = None, max_buffered: int = 10_000,
                 bus: can.BusABC | None = None, interlock: Callable[[float, float], str | None] | None = None,
                 realtime: Callable[[], float] = time.time) -> None:
        """``bus``: an already open bus to use (a lock-step simulator's); it is never closed on an error, only
        "reopened" (reused). Otherwise ``bus_factory`` (default: ``config.bus``) opens it. ``interlock`` is the
        safety gate: see ``ScoutDriverStage``."""
        self.config = config
        self.clock = clock or MonotonicClock()
        self._realtime = realtime                 # the clock of kernel receive stamps (threaded mode only)
        self.stage = ScoutDriverStage(config, geometry, interlock=interlock)
        self.lock = threading.Lock()              # guards the stage (commands come from other threads)
        self._given_bus = bus
        self._bus_factory = (lambda: bus) if bus is not None else (bus_factory or open_bus_factory(config))
        self._buffer: collections.deque = collections.deque(maxlen=max_buffered)
        self._sink = sink or self._buffer.append
        self._bus: can.BusABC | None = None
        self._backoff_s = config.reopen_backoff_min_s    # the delay before the next reopen attempt
        self._reopen_at_s = 0.0
        self._opened_s: float | None = None
        self._stopping = threading.Event()
        self._thread: threading.Thread | None = None
        self.reopens = 0
        self.command_intervals = IntervalHistogram()     # 0x111 frames actually sent
        self.slot_lag = SlotLag()                        # threaded: how late each command slot was served
        self.error: BaseException | None = None   # an unexpected exception that ended the I/O thread

    # --- both modes -----------------------------------------------------------------------------------------
    def open(self) -> "ScoutBaseDriver":
        """Open the bus (errors here are the caller's: a wrong interface name must fail loudly)."""
        self._bus = self._bus_factory()
        self._opened_s = self.clock.now()
        return self

    def command(self, v_mps: float, omega_radps: float, now: float | None = None) -> list[Event]:
        """The velocity to hold; returns (and, threaded, also sinks) the refusal event of a bad one."""
        now = self.clock.now() if now is None else now
        with self.lock:
            return self.stage.set_command(v_mps, omega_radps, now)

    def stop_motion(self, now: float | None = None) -> None:
        with self.lock:
            self.stage.stop(self.clock.now() if now is None else now)

    @property
    def bus_open(self) -> bool:
        return self._bus is not None

    # --- stepped mode ---------------------------------------------------------------------------------------
    def receive(self, now: float) -> StepOutput:
        """Everything pending on the bus now (non-blocking), stamped ``now``; reopens a failed bus when due."""
        out = StepOutput()
        if self._bus is None:
            self._reopen_if_due(now, out)
            if self._bus is None:
                return out
        received: list[Rx] = []
        for _ in range(10_000):
            try:
                msg = self._bus.recv(timeout=0)
            except BUS_ERRORS as exc:
                out.extend(self._on_rx(received))
                out.events += self._fail(now, f"recv: {type(exc).__name__}: {exc}")
                return out
            if msg is None:
                break
            received.append((now, msg))
            if is_bus_off(msg):
                out.extend(self._on_rx(received))
                out.events += self._fail(now, "bus-off error frame")
                return out
        return out.extend(self._on_rx(received))

    def send_due(self, now: float) -> StepOutput:
        """Tick the stage (freshness, mode entry, the command slot) and send the frames due now."""
        with self.lock:
            out = self.stage.tick(now)
        if self._bus is None:
            out.frames = []                      # nothing to send on; the reopen brings the base back
            return out
        out.events += self._send(out.frames, now)
        return out

    def step(self, now: float) -> StepOutput:
        """``receive`` then ``send_due`` (a caller with nothing to decide in between)."""
        return self.receive(now).extend(self.send_due(now))

    # --- threaded mode --------------------------------------------------------------------------------------
    def start(self) -> "ScoutBaseDriver":
        """Open the bus and start the I/O thread."""
        self.open()
        self._thread = threading.Thread(target=self._run, name="scout-can", daemon=True)
        self._thread.start()
        return self

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def drain(self) -> list:
        """Messages and events delivered since the last call (when no custom sink was given)."""
        out = []
        while self._buffer:
            out.append(self._buffer.popleft())
        return out

    def close(self, timeout_s: float = 2.0) -> None:
        """Stop the I/O thread (if any); zero goes out before the bus is shut."""
        self._stopping.set()
        if self._thread is not None and self._thread.is_alive():
            self._thread.join(timeout_s)
        else:
            self._shutdown_bus(send_zero=True)

    def _run(self) -> None:
        period = self.config.command_period_s
        next_tick = self.clock.now()
        self._raise_thread_priority()
        try:
            while not self._stopping.is_set():
                now = self.clock.now()
                if self._bus is None:
                    out = StepOutput()
                    wait = self._reopen_at_s - now
                    if wait > 0 and self._stopping.wait(wait / getattr(self.clock, "speed", 1.0)):
                        break
                    self._reopen_if_due(self.clock.now(), out)
                    self._deliver(out)
                    next_tick = self.clock.now()
                    continue
                if now < next_tick:
                    self._receive_blocking(min(next_tick - now, 0.05))
                    continue
                self.slot_lag.note(now - next_tick, period)
                self._deliver(self.send_due(now))
                next_tick = now + period if now - next_tick > period else next_tick + period
        except BaseException as exc:  # a bug: keep it visible to the owner, still try to stop the base
            self.error = exc
            self._sink(Event(self.clock.now(), SOURCE, "driver_crashed", f"{type(exc).__name__}: {exc}",
                             Severity.ERROR))
        finally:
            self._shutdown_bus(send_zero=True)

    def _raise_thread_priority(self) -> None:
        """This thread's nice lowered by ``io_thread_nice_offset`` (an event when the system refuses)."""
        offset = self.config.io_thread_nice_offset
        if offset == 0 or not hasattr(os, "setpriority"):
            return
        try:
            tid = threading.get_native_id()
            os.setpriority(os.PRIO_PROCESS, tid, max(-20, os.getpriority(os.PRIO_PROCESS, tid) + offset))
        except OSError as exc:
            self._sink(Event(self.clock.now(), SOURCE, "thread_priority_refused",
                             f"nice {offset:+d} for the CAN thread: {exc.strerror or exc}", Severity.INFO))

    def _receive_blocking(self, timeout_s: float) -> None:
        try:
            msg = self._bus.recv(timeout=timeout_s / getattr(self.clock, "speed", 1.0))
        except BUS_ERRORS as exc:
            self._deliver(StepOutput(events=self._fail(self.clock.now(), f"recv: {type(exc).__name__}: {exc}")))
            return
        if msg is None:
            return
        now = self.clock.now()
        out = self._on_rx([(self._arrival(now, msg), msg)])
        if is_bus_off(msg):
            out.events += self._fail(now, "bus-off error frame")
        self._deliver(out)

    def _arrival(self, now: float, msg: can.Message) -> float:
        """When ``msg`` reached the host, on the injected clock: ``now`` minus the kernel stamp's age (scaled for a
        faster sim clock). A stamp that is not a recent realtime one (a virtual bus, a replayed log) gives ``now``."""
        age_s = self._realtime() - float(msg.timestamp or 0.0)
        if not 0.0 <= age_s < 0.5:
            return now
        return now - age_s * getattr(self.clock, "speed", 1.0)

    # --- internals ------------------------------------------------------------------------------------------
    def _on_rx(self, received: list[Rx]) -> StepOutput:
        if not received:
            return StepOutput()
        with self.lock:
            return self.stage.receive(received)

    def _send(self, frames: list, now: float) -> list[Event]:
        for frame in frames:
            try:
                self._bus.send(frame)
            except BUS_ERRORS as exc:
                return self._fail(now, f"send: {type(exc).__name__}: {exc}")
            if frame.arbitration_id == c.MOTION_COMMAND:
                self.command_intervals.add(now)
        return []

    def _deliver(self, out: StepOutput) -> None:
        for item in out.messages:
            self._sink(item)
        for item in out.events:
            self._sink(item)

    def _fail(self, now: float, detail: str) -> list[Event]:
        if self._opened_s is not None and now - self._opened_s > 2.0 * self.config.reopen_backoff_max_s:
            self._backoff_s = self.config.reopen_backoff_min_s      # it had been healthy: start over
        with self.lock:
            events = self.stage.bus_error(now, f"{detail}; reopening in {self._backoff_s:.2f} s")
        self._reopen_at_s = now + self._backoff_s
        self._backoff_s = min(2.0 * self._backoff_s, self.config.reopen_backoff_max_s)
        self._shutdown_bus(send_zero=False)
        return events

    def _reopen_if_due(self, now: float, out: StepOutput) -> None:
        if now < self._reopen_at_s or self._stopping.is_set():
            return
        try:
            self._bus = self._bus_factory()
        except BUS_ERRORS as exc:
            self._reopen_at_s = now + self._backoff_s
            out.events.append(Event(now, SOURCE, "bus_reopen_failed", f"{type(exc).__name__}: {exc}; next try "
                                    f"in {self._backoff_s:.2f} s", Severity.ERROR))
            self._backoff_s = min(2.0 * self._backoff_s, self.config.reopen_backoff_max_s)
            return
        self.reopens += 1
        self._opened_s = now
        with self.lock:
            out.events += self.stage.bus_reopened(now)

    def _shutdown_bus(self, send_zero: bool) -> None:
        bus, self._bus = self._bus, None
        if bus is None:
            return
        try:
            if send_zero:
                with self.lock:
                    frames = self.stage.shutdown(self.clock.now())
                for frame in frames:
                    bus.send(frame)
                    self.command_intervals.add(self.clock.now())
        except BUS_ERRORS:
            pass                       # the bus is already gone; the base's own 500 ms timeout stops it
        finally:
            if bus is not self._given_bus:
                try:
                    bus.shutdown()
                except BUS_ERRORS:
                    pass
