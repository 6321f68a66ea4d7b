"""The runtime's sensor inputs, each with one method the tick calls: ``take() -> list of scans`` (revolutions or
planar scans completed since the last call). Nothing here decides anything.

* ``InlineLidar``: VLP-16 payloads read without blocking and decoded on the caller's thread (lock-step
  simulator, replay: the caller owns time).
* ``LidarIngest``: a thread that drains the UDP socket promptly (a blocked socket drops packets in the kernel),
  decodes and assembles revolutions, and hands them over through a bounded queue (robot, realtime simulator).
* ``ScanInput``: planar scans from the simulator's ``scan2d`` link.

Each calls ``on_scan(stamp_s)`` when a scan completes (the input-health record of its arrival) and
``on_packet(payload, stamp_s)`` per lidar packet (the recorder).
"""
from __future__ import annotations

import collections
import threading
import time
from collections import Counter
from typing import Callable, Protocol

from drivers.vlp16.pipeline import Vlp16FrontEnd
from drivers.vlp16.sources import PacketSource

from .messages import Event, PlanarScan, Revolution, Severity

OnScan = Callable[[float], None]
OnPacket = Callable[[bytes, float], None]


class ScanSource(Protocol):
    """Planar scans ready now (the simulator's scan2d mode); the runtime never waits on it."""

    def read(self) -> list[PlanarScan]: ...


class InlineLidar:
    def __init__(self, source: PacketSource, front: Vlp16FrontEnd, on_scan: OnScan | None = None,
                 on_packet: OnPacket | None = None) -> None:
        self.source, self.front = source, front
        self.on_scan, self.on_packet = on_scan, on_packet
        self.revolutions = 0

    def take(self) -> list[Revolution]:
        packets = self.source.read(100_000, 0.0)
        if self.on_packet is not None:
            for p in packets:
                self.on_packet(p.payload, p.stamp_s)
        revs = [r for r in self.front.step(packets) if not r.partial_start] if packets else []
        for r in revs:
            if self.on_scan is not None:
                self.on_scan(r.stamp_s)
        self.revolutions += len(revs)
        return revs

    def take_events(self) -> list[Event]:
        return self.front.take_events()

    @property
    def stats(self) -> dict:
        return {"revolutions": self.revolutions, **dict(self.front.stats), **dict(getattr(self.source, "stats", {}))}

    def close(self) -> None:
        pass


class LidarIngest:
    """The lidar loop on its own thread: ``read`` (blocking up to ``poll_s``), decode, assemble, queue."""

    def __init__(self, source: PacketSource, front: Vlp16FrontEnd, on_scan: OnScan | None = None,
                 on_packet: OnPacket | None = None, max_queued: int = 50, poll_s: float = 0.02) -> None:
        self.source, self.front = source, front
        self.on_scan, self.on_packet = on_scan, on_packet
        self.poll_s = poll_s
        self._queue: collections.deque[Revolution] = collections.deque()
        self._max_queued = max_queued
        self._events: collections.deque[Event] = collections.deque(maxlen=1000)
        self._stopping = threading.Event()
        self._thread = threading.Thread(target=self._run, name="lidar-ingest", daemon=True)
        self.counts: Counter[str] = Counter()
        self.busy_s = 0.0                  # perf_counter seconds in decode + assembly (profiling only)
        self.max_step_s = 0.0              # the longest batch (the socket is not drained meanwhile)
        self.error: BaseException | None = None

    def start(self) -> "LidarIngest":
        self._thread.start()
        return self

    @property
    def running(self) -> bool:
        return self._thread.is_alive()

    def _run(self) -> None:
        try:
            while not self._stopping.is_set():
                packets = self.source.read(2_000, self.poll_s)
                if not packets:
                    continue
                t0 = time.perf_counter()
                self.counts["packets"] += len(packets)
                if self.on_packet is not None:
                    for p in packets:
                        self.on_packet(p.payload, p.stamp_s)
                for rev in self.front.step(packets):
                    if rev.partial_start:
                        continue
                    if len(self._queue) >= self._max_queued:      # the tick stalled: keep the newest
                        self._queue.popleft()
                        self.counts["revolutions_dropped"] += 1
                    self._queue.append(rev)
                    self.counts["revolutions"] += 1
                    if self.on_scan is not None:
                        self.on_scan(rev.stamp_s)
                self._events.extend(self.front.take_events())
                step = time.perf_counter() - t0
                self.busy_s += step
                self.max_step_s = max(self.max_step_s, step)
        except BaseException as exc:        # a bug: stop feeding (the lidar goes stale, the gate holds zero)
            self.error = exc
            self._events.append(Event(0.0, "vlp16", "ingest_crashed", f"{type(exc).__name__}: {exc}",
                                      Severity.ERROR))

    def take(self) -> list[Revolution]:
        out = []
        while self._queue:
            out.append(self._queue.popleft())
        return out

    def take_events(self) -> list[Event]:
        out = []
        while self._events:
            out.append(self._events.popleft())
        return out

    @property
    def stats(self) -> dict:
        return {**dict(self.counts), **dict(self.front.stats), **dict(getattr(self.source, "stats", {}))}

    def close(self, timeout_s: float = 2.0) -> None:
        self._stopping.set()
        if self._thread.is_alive():
            self._thread.join(timeout_s)


class ScanInput:
    def __init__(self, scans: ScanSource, on_scan: OnScan | None = None) -> None:
        self.scans, self.on_scan = scans, on_scan
        self.revolutions = 0

    def take(self) -> list[PlanarScan]:
        scans = self.scans.read()
        for s in scans:
            if self.on_scan is not None:
                self.on_scan(s.stamp_s)
        self.revolutions += len(scans)
        return scans

    def take_events(self) -> list[Event]:
        return []

    @property
    def stats(self) -> dict:
        return {"revolutions": self.revolutions, **dict(getattr(self.scans, "stats", {}))}

    def close(self) -> None:
        pass
