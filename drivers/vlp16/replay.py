"""Send a capture to a UDP port at its recorded pace (or N x faster), so the live path is tested with real packets.

Time is injected: the replayer paces on the clock it is given (``MonotonicClock`` live; a ``SimClock`` makes it
instantaneous and deterministic). Sends go to loopback unless told otherwise.
"""
from __future__ import annotations

import socket
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

from runtime.clock import Clock, MonotonicClock

from .packets import DATA_PORT, POSITION_PORT
from .sources import Packet, PcapSource


@dataclass
class ReplayStats:
    sent: int = 0
    late: int = 0                  # packets sent more than ``late_threshold_s`` after their due time
    max_late_s: float = 0.0
    send_errors: int = 0
    duration_s: float = 0.0


def load_capture(path: str | Path, data_port: int = DATA_PORT, position_port: int = POSITION_PORT) -> list[Packet]:
    """All data and position packets of a capture, stamped with the capture's time, ``port`` = original port."""
    source = PcapSource(path, data_port, position_port)
    out: list[Packet] = []
    while chunk := source.read(10_000):
        out.extend(chunk)
    return out


class Replayer:
    """Sends ``packets`` to ``host``; ``port_map`` maps a packet's original port to the destination port."""

    def __init__(self, packets: Sequence[Packet], host: str = "127.0.0.1", port_map: dict[int, int] | None = None,
                 speed: float = 1.0, clock: Clock | None = None, late_threshold_s: float = 0.002) -> None:
        if speed < 0:
            raise ValueError("speed must be >= 0 (0 = as fast as possible)")
        self.packets = packets
        self.host = host
        self.port_map = port_map or {}
        self.speed = speed
        self.clock = clock or MonotonicClock()
        self.late_threshold_s = late_threshold_s

    def run(self, stop=None) -> ReplayStats:
        """Send everything (or until ``stop.is_set()``); return what happened."""
        stats = ReplayStats()
        if not self.packets:
            return stats
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_BROADCAST, 1)
        try:
            t0, s0 = self.clock.now(), self.packets[0].stamp_s
            for p in self.packets:
                if stop is not None and stop.is_set():
                    break
                if self.speed > 0:
                    wait = t0 + (p.stamp_s - s0) / self.speed - self.clock.now()
                    if wait > 0:
                        self.clock.sleep(wait)
                    elif -wait > self.late_threshold_s:
                        stats.late += 1
                        stats.max_late_s = max(stats.max_late_s, -wait)
                try:
                    sock.sendto(p.payload, (self.host, self.port_map.get(p.port, p.port)))
                    stats.sent += 1
                except OSError:
                    stats.send_errors += 1
            stats.duration_s = self.clock.now() - t0
        finally:
            sock.close()
        return stats
