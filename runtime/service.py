"""The systemd side of ``hexplore run``: READY, STATUS, a watchdog that is pinged only while every loop is healthy,
STOPPING. One ``LiveRun`` observer (``observer(now, run)``, called after every tick; runtime/live.py).

* ``READY=1`` on the first tick: the warm-up is over and the loops have started.
* ``WATCHDOG=1`` every ``WatchdogSec / 2``, but only while ``problems(now, run)`` is empty:
  the lidar ingest thread and the CAN thread alive and without error; the CAN thread's command slots advancing
  within the interval (a thread blocked in a send is alive but not serving); the main tick's previous call within
  the interval (the tick calls this observer, so a hung tick sends nothing; after the hang its first call sees the
  gap). Withheld pings make systemd kill and restart the service (``Restart=on-failure``) one interval later.
  A stale input (lidar, odometry, base feedback, map) does not withhold them: the loops are fine, the safety gate
  already holds zero until the input is back, and a restart would lose the map without bringing back a lidar that
  was unplugged (the bus driver reopens CAN itself). STATUS names it (``waiting: lidar stale 3.2 s``).
* ``STATUS=`` at most once a second: the supervisor's state, input ages, and why the watchdog is withheld if it is.
* ``STOPPING=1`` from ``stopping()`` when the run ends (robot_run calls it).

Time is the run's: ``now`` comes from the tick, this module never reads a clock. Without ``NOTIFY_SOCKET`` every
call is one attribute test.
"""
from __future__ import annotations

import math
import os
from typing import Mapping

from .sdnotify import Notifier, watchdog_interval_s

RECHECK_S = 0.1          # while withheld: how often the loops are looked at again
SHORT = {"revolutions": "lidar", "odometry": "odom", "base_feedback": "base", "map": "map"}


class ServiceWatchdog:
    def __init__(self, notifier: Notifier, interval_s: float | None, status_period_s: float = 1.0) -> None:
        """``interval_s``: WatchdogSec (None: READY/STATUS/STOPPING only, no pings)."""
        if interval_s is not None and not (math.isfinite(interval_s) and interval_s > 0):
            raise ValueError(f"watchdog interval must be > 0 s, got {interval_s!r}")
        self.notifier = notifier
        self.interval_s = interval_s
        self.ping_period_s = None if interval_s is None else interval_s / 2.0
        self.status_period_s = status_period_s
        self.ready_s: float | None = None
        self.pings = 0
        self.withheld = 0                       # pings due but not sent (a loop unhealthy)
        self.last_problems: list[str] = []
        self._prev_call_s: float | None = None
        self._next_ping_s = -math.inf
        self._next_status_s = -math.inf
        self._can_slots = -1
        self._can_progress_s = math.inf
        self._stopped = False

    @classmethod
    def from_environ(cls, environ: Mapping[str, str] = os.environ) -> "ServiceWatchdog":
        return cls(Notifier.from_environ(environ), watchdog_interval_s(environ))

    @property
    def enabled(self) -> bool:
        return self.notifier.enabled

    # --- the observer ---------------------------------------------------------------------------------------
    def __call__(self, now: float, run) -> None:
        if not self.notifier.enabled or self._stopped:
            return
        prev, self._prev_call_s = self._prev_call_s, now
        self._note_can(now, run)                   # every tick: one int compared
        if self.ready_s is None:
            self.ready_s = now
            self.notifier.ready(self._status(now, run, []))
            self._next_status_s = now + self.status_period_s
        ping_due = self.ping_period_s is not None and now >= self._next_ping_s
        status_due = now >= self._next_status_s
        if not (ping_due or status_due):
            return
        problems = self.problems(now, run, prev)
        self.last_problems = problems
        if ping_due:
            if problems:
                self.withheld += 1
                self._next_ping_s = now + min(RECHECK_S, self.ping_period_s)    # resume promptly, check cheaply
            else:
                self.notifier.watchdog()
                self.pings += 1
                self._next_ping_s = now + self.ping_period_s
        if status_due:
            self.notifier.status(self._status(now, run, problems))
            self._next_status_s = now + self.status_period_s

    def problems(self, now: float, run, prev_call_s: float | None = None) -> list[str]:
        """Why the loops are not healthy now (empty: healthy). ``prev_call_s``: the main tick's previous call."""
        limit = self.interval_s if self.interval_s is not None else math.inf
        out = []
        for name, loop in (("lidar", run.lidar), ("can", run.driver)):
            error = getattr(loop, "error", None)
            if error is not None:
                out.append(f"{name} thread crashed ({type(error).__name__})")
            elif not getattr(loop, "running", True):          # ScanInput (the simulator's scan2d) has no thread
                out.append(f"{name} thread stopped")
        if now - self._can_progress_s > limit:
            out.append(f"can slots stalled {now - self._can_progress_s:.1f} s")
        if prev_call_s is not None and now - prev_call_s > limit:
            out.append(f"main tick late {now - prev_call_s:.1f} s")
        return out

    def waiting_for(self, now: float, run) -> list[str]:
        """The inputs stale beyond their own timeout now (reported in STATUS; the gate holds zero meanwhile)."""
        since = self.ready_s if self.ready_s is not None else now
        out = []
        for name, row in run.runtime.health.table(now).items():
            age = row["age_s"]
            seen = since if age is None else max(now - age, since)      # never seen: missing since READY
            stale_for = now - seen - row["timeout_s"]
            if stale_for > 0:
                out.append(f"{SHORT.get(name, name)} stale {stale_for:.1f} s")
        return out

    def stopping(self, reason: str | None = None) -> None:
        """STOPPING=1 (once), with the end reason as the last STATUS."""
        if self._stopped or not self.notifier.enabled:
            return
        self._stopped = True
        self.notifier.stopping(f"stopping: {reason}" if reason else "stopping")

    def close(self) -> None:
        self.notifier.close()

    # --- internals ------------------------------------------------------------------------------------------
    def _note_can(self, now: float, run) -> None:
        slots = run.driver.slot_lag.slots
        if slots != self._can_slots:
            self._can_slots = slots
            self._can_progress_s = now

    def _status(self, now: float, run, problems: list[str]) -> str:
        health = run.runtime.health
        ages = []
        for name in health.names:
            age = health.age_s(name, now)
            ages.append(f"{SHORT.get(name, name)} " + ("-" if math.isinf(age) else f"{age:.2f}s"))
        text = f"{run.runtime.supervisor.state.value}; ages {' '.join(ages)}"
        waiting = self.waiting_for(now, run)
        if waiting:
            text += "; waiting: " + ", ".join(waiting)
        if self.ping_period_s is None:
            return text
        return text + ("; watchdog withheld: " + ", ".join(problems) if problems else "; watchdog ok")

