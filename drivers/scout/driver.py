"""The live Scout-Mini driver: a thin I/O wrapper around ``ScoutDriverStage`` that owns the python-can bus.

One I/O thread does everything with the bus, so nothing else touches it: it blocks in ``recv`` until the next
command slot (each frame is stamped on arrival with the injected clock, so odometry poses carry the receive time),
ticks the stage at ``command_rate_hz`` and sends what the stage returns. A bus error (CanOperationError, ENOBUFS,
any OSError, a bus-off error frame) is an event: the bus is shut, reopened after a backoff that doubles up to
``reopen_backoff_max_s``, and the stage re-enters CAN mode. ``close()`` sends zero before shutting the bus.
"""
from __future__ import annotations

import collections
import threading
from typing import Callable

import can

from runtime.clock import Clock, MonotonicClock
from runtime.messages import Event, Severity
from runtime.robot import RobotGeometry

from .bus import BUS_ERRORS, open_bus
from .config import BaseConfig
from .protocol import SOURCE, ScoutDriverStage, StepOutput

CAN_ERR_BUSOFF = 0x40              # linux/can/error.h: error-frame class bit for bus-off


def is_bus_off(msg: can.Message) -> bool:
    return bool(msg.is_error_frame and msg.arbitration_id & CAN_ERR_BUSOFF)


class ScoutBaseDriver:
    def __init__(self, config: BaseConfig = BaseConfig(), geometry: RobotGeometry = RobotGeometry(),
                 clock: Clock | None = None, bus_factory: Callable[[], can.BusABC] | None = None,
                 sink: Callable[[object], None] | None = None, max_buffered: int = 10_000) -> None:
        self.config = config
        self.clock = clock or MonotonicClock()
        self.stage = ScoutDriverStage(config, geometry)
        self.lock = threading.Lock()              # guards the stage (commands come from other threads)
        self._bus_factory = bus_factory or (lambda: open_bus(config.bus))
        self._buffer: collections.deque = collections.deque(maxlen=max_buffered)
        self._sink = sink or self._buffer.append
        self._bus: can.BusABC | None = None
        self._backoff_s = config.reopen_backoff_min_s    # the delay before the next reopen attempt
        self._opened_s: float | None = None
        self._stopping = threading.Event()
        self._thread = threading.Thread(target=self._run, name="scout-can", daemon=True)
        self.reopens = 0
        self.error: BaseException | None = None   # an unexpected exception that ended the I/O thread

    # --- API (any thread) -----------------------------------------------------------------------------------
    def start(self) -> "ScoutBaseDriver":
        """Open the bus (errors here are the caller's: a wrong interface name must fail loudly) and start."""
        self._bus = self._bus_factory()
        self._opened_s = self.clock.now()
        self._thread.start()
        return self

    def command(self, v_mps: float, omega_radps: float) -> None:
        with self.lock:
            events = self.stage.set_command(v_mps, omega_radps, self.clock.now())
        for e in events:
            self._sink(e)

    def stop_motion(self) -> None:
        with self.lock:
            self.stage.stop(self.clock.now())

    def drain(self) -> list:
        """Messages and events delivered since the last call (when no custom sink was given)."""
        out = []
        while self._buffer:
            out.append(self._buffer.popleft())
        return out

    def close(self, timeout_s: float = 2.0) -> None:
        self._stopping.set()
        if self._thread.is_alive():
            self._thread.join(timeout_s)
        else:
            self._shutdown_bus(send_zero=True)

    # --- the I/O thread -------------------------------------------------------------------------------------
    def _run(self) -> None:
        period = self.config.command_period_s
        next_tick = self.clock.now()
        try:
            while not self._stopping.is_set():
                if self._bus is None:
                    self._reopen()
                    next_tick = self.clock.now()
                    continue
                now = self.clock.now()
                if now < next_tick:
                    self._receive(min(next_tick - now, 0.05))
                    continue
                with self.lock:
                    out = self.stage.tick(now)
                self._deliver(out)
                self._send(out.frames, now)
                next_tick = now + period if now - next_tick > period else next_tick + period
        except BaseException as exc:  # a bug: keep it visible to the owner, still try to stop the base
            self.error = exc
            self._sink(Event(self.clock.now(), SOURCE, "driver_crashed", f"{type(exc).__name__}: {exc}",
                             Severity.ERROR))
        finally:
            self._shutdown_bus(send_zero=True)

    def _receive(self, timeout_s: float) -> None:
        try:
            msg = self._bus.recv(timeout=timeout_s)
        except BUS_ERRORS as exc:
            self._fail(f"recv: {type(exc).__name__}: {exc}")
            return
        if msg is None:
            return
        stamp = self.clock.now()
        with self.lock:
            out = self.stage.receive([(stamp, msg)])
        self._deliver(out)
        if is_bus_off(msg):
            self._fail("bus-off error frame")

    def _send(self, frames: list, now: float) -> None:
        for frame in frames:
            try:
                self._bus.send(frame)
            except BUS_ERRORS as exc:
                self._fail(f"send: {type(exc).__name__}: {exc}")
                return

    def _deliver(self, out: StepOutput) -> None:
        for item in out.messages:
            self._sink(item)
        for item in out.events:
            self._sink(item)

    def _fail(self, detail: str) -> None:
        now = self.clock.now()
        if self._opened_s is not None and now - self._opened_s > 2.0 * self.config.reopen_backoff_max_s:
            self._backoff_s = self.config.reopen_backoff_min_s      # it had been healthy: start over
        with self.lock:
            events = self.stage.bus_error(now, f"{detail}; reopening in {self._backoff_s:.2f} s")
        for e in events:
            self._sink(e)
        self._shutdown_bus(send_zero=False)

    def _reopen(self) -> None:
        delay = self._backoff_s
        self._backoff_s = min(2.0 * self._backoff_s, self.config.reopen_backoff_max_s)
        if self._stopping.wait(delay):
            return
        try:
            self._bus = self._bus_factory()
        except BUS_ERRORS as exc:
            self._sink(Event(self.clock.now(), SOURCE, "bus_reopen_failed",
                             f"{type(exc).__name__}: {exc}; next try in {self._backoff_s:.2f} s", Severity.ERROR))
            return
        self.reopens += 1
        self._opened_s = self.clock.now()
        with self.lock:
            events = self.stage.bus_reopened(self._opened_s)
        for e in events:
            self._sink(e)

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
        except BUS_ERRORS:
            pass                       # the bus is already gone; the base's own 500 ms timeout stops it
        finally:
            try:
                bus.shutdown()
            except BUS_ERRORS:
                pass
