"""Injected time. Stages never read the wall clock: they are handed ``now`` or a ``Clock``.

``MonotonicClock`` is the live app's clock; ``SimClock`` is advanced by the simulator (lock-step) or replay.
``RateKeeper`` paces a loop at a fixed rate on either clock and counts lag and overruns, like openpilot's.
"""
from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from typing import Protocol


class Clock(Protocol):
    def now(self) -> float: ...
    def sleep(self, seconds: float) -> None: ...


class MonotonicClock:
    """Host monotonic time (the only place the app reads the real clock)."""

    def now(self) -> float:
        return time.monotonic()

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            time.sleep(seconds)


class SimClock:
    """A clock that moves only when told to. ``sleep`` advances it, so a paced loop runs as fast as the CPU
    allows and stays deterministic."""

    def __init__(self, start_s: float = 0.0) -> None:
        self._t = float(start_s)
        self._lock = threading.Lock()

    def now(self) -> float:
        return self._t

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            self.advance(seconds)

    def advance(self, seconds: float) -> float:
        if seconds < 0:
            raise ValueError("a clock cannot go backwards")
        with self._lock:
            self._t += seconds
            return self._t

    def set(self, t_s: float) -> None:
        with self._lock:
            if t_s < self._t:
                raise ValueError(f"a clock cannot go backwards ({t_s} < {self._t})")
            self._t = float(t_s)


@dataclass
class RateStats:
    frames: int = 0
    lagged_frames: int = 0       # frames that started later than lag_threshold after their slot
    overruns: int = 0            # frames that took longer than the whole period
    max_lag_s: float = 0.0
    total_lag_s: float = 0.0


class RateKeeper:
    """Keeps a loop at ``rate_hz``. Call ``keep_time()`` at the end of each frame: it sleeps until the next slot
    and returns True when the frame was late. A frame more than a whole period late re-anchors the schedule
    instead of bursting to catch up (a control loop must not fire a volley of stale commands)."""

    def __init__(self, rate_hz: float, clock: Clock, lag_threshold_s: float | None = None) -> None:
        if rate_hz <= 0:
            raise ValueError("rate_hz must be positive")
        self.period_s = 1.0 / rate_hz
        self.clock = clock
        self.lag_threshold_s = self.period_s * 0.1 if lag_threshold_s is None else lag_threshold_s
        self.stats = RateStats()
        self._next_s = clock.now() + self.period_s
        self._frame_start_s = clock.now()

    @property
    def frame(self) -> int:
        return self.stats.frames

    def remaining_s(self) -> float:
        return self._next_s - self.clock.now()

    def keep_time(self) -> bool:
        now = self.clock.now()
        lag_s = now - self._next_s
        late = lag_s > self.lag_threshold_s
        s = self.stats
        s.frames += 1
        if now - self._frame_start_s > self.period_s:
            s.overruns += 1
        if late:
            s.lagged_frames += 1
            s.total_lag_s += lag_s
            s.max_lag_s = max(s.max_lag_s, lag_s)
        if lag_s > self.period_s:
            self._next_s = now + self.period_s          # re-anchor: skip missed slots
        else:
            self.clock.sleep(self._next_s - now)
            self._next_s += self.period_s
        self._frame_start_s = self.clock.now()
        return late


class ScaledClock:
    """Host monotonic time run ``speed`` times faster, counted from ``epoch_monotonic_s`` (sim time 0): the
    simulator's realtime mode, where two processes that agree on the epoch share one sim clock through the host's
    CLOCK_MONOTONIC. ``sleep`` waits the wall time a sim interval takes; ``at`` converts a monotonic stamp (a
    kernel receive time) to this clock."""

    def __init__(self, speed: float = 1.0, epoch_monotonic_s: float | None = None) -> None:
        if not speed > 0:
            raise ValueError(f"speed must be > 0 (got {speed})")
        self.speed = float(speed)
        self.epoch_monotonic_s = time.monotonic() if epoch_monotonic_s is None else float(epoch_monotonic_s)

    def now(self) -> float:
        return self.at(time.monotonic())

    def at(self, monotonic_s: float) -> float:
        return (monotonic_s - self.epoch_monotonic_s) * self.speed

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            time.sleep(seconds / self.speed)
