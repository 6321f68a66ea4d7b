"""Lidar ingest under load (``hexplore bench ingest``): a capture looped with re-stamped times, sent over loopback
UDP at N x its real rate by another process (the sensor is another device), received by the runtime's own
``LidarIngest`` thread (drain, decode, assemble) while this process's main thread does nothing else.

Drops are counted twice: packets sent minus packets received, and the kernel's ``SO_RXQ_OVFL`` counter. The
looped packets get a continuous time-of-hour (each loop starts one packet period after the last one ended), so the
stream is one long, gap-free recording; at N x the sensor's clock runs N times faster than the host's, which the
lidar clock reports as drift (counted, not a drop).
"""
from __future__ import annotations

import multiprocessing as mp
import socket
import struct
import time
from dataclasses import dataclass
from pathlib import Path

from runtime.clock import MonotonicClock

from drivers.vlp16.config import Vlp16Config
from drivers.vlp16.packets import DATA_PORT
from drivers.vlp16.pipeline import Vlp16FrontEnd
from drivers.vlp16.replay import load_capture
from drivers.vlp16.sources import UdpSource

_TOH_OFFSET = 1200
_HOUR_US = 3_600_000_000


@dataclass(frozen=True)
class LoadResult:
    speed: float
    seconds: float
    sent: int
    received: int
    kernel_drops: int
    revolutions: int
    sender_late: int
    ingest_busy_fraction: float
    clock_events: int

    @property
    def drops(self) -> int:
        return max(0, self.sent - self.received) + self.kernel_drops

    def as_dict(self) -> dict:
        return {**self.__dict__, "drops": self.drops, "packets_per_s": round(self.sent / self.seconds, 1)}


def looped_payloads(capture: Path) -> tuple[list[bytes], list[float], float]:
    """The capture's data packets, their offsets from the first (s) and the period of one loop (s)."""
    packets = [p for p in load_capture(capture) if p.port == DATA_PORT and len(p.payload) == 1206]
    if len(packets) < 2:
        raise ValueError(f"{capture}: fewer than two VLP-16 data packets")
    t0 = packets[0].stamp_s
    offsets = [p.stamp_s - t0 for p in packets]
    step = (offsets[-1] - offsets[0]) / (len(offsets) - 1)
    return [p.payload for p in packets], offsets, offsets[-1] + step


def _send(port: int, capture: str, speed: float, seconds: float, go, result) -> None:
    payloads, offsets, loop_s = looped_payloads(Path(capture))
    toh0 = struct.unpack_from("<I", payloads[0], _TOH_OFFSET)[0]
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sent = late = 0
    go.wait()
    start = time.monotonic()
    loop = 0
    try:
        while True:
            for payload, off in zip(payloads, offsets):
                t_sensor = loop * loop_s + off
                due = start + t_sensor / speed
                if t_sensor / speed >= seconds:
                    return
                wait = due - time.monotonic()
                if wait > 0.0005:
                    time.sleep(wait)
                elif wait < -0.005:
                    late += 1
                buf = bytearray(payload)
                struct.pack_into("<I", buf, _TOH_OFFSET, (toh0 + int(t_sensor * 1e6)) % _HOUR_US)
                sock.sendto(buf, ("127.0.0.1", port))
                sent += 1
            loop += 1
    finally:
        sock.close()
        result.put((sent, late))


def run_load(capture: Path, speed: float, seconds: float, config: Vlp16Config | None = None) -> LoadResult:
    from runtime.inputs import LidarIngest
    if not (speed > 0 and seconds > 0):
        raise ValueError("speed and seconds must be > 0")
    config = config or Vlp16Config()
    udp = UdpSource("127.0.0.1", 0, None, config.rcvbuf_bytes, clock=MonotonicClock())
    ingest = LidarIngest(udp, Vlp16FrontEnd(config))
    ctx = mp.get_context("spawn")
    go, result = ctx.Event(), ctx.Queue()
    sender = ctx.Process(target=_send, args=(udp.data_port, str(capture), speed, seconds, go, result), daemon=True)
    sender.start()
    try:
        ingest.start()
        time.sleep(0.5 if sender.is_alive() else 0.0)      # the spawned sender has loaded the capture by now
        go.set()
        wall0 = time.perf_counter()
        sent, late = result.get(timeout=seconds + 120)
        time.sleep(0.5)                                     # the last packets are in flight
        wall = time.perf_counter() - wall0
    finally:
        sender.join(10)
        if sender.is_alive():
            sender.kill()
        ingest.close()
        udp.close()
    stats = ingest.stats
    events = ingest.take_events()
    return LoadResult(speed, seconds, sent, int(stats.get("received", 0)), int(stats.get("kernel_drops", 0)),
                      int(stats.get("revolutions", 0)), late, round(ingest.busy_s / wall, 4),
                      sum(1 for e in events if e.source != "vlp16" or "clock" in e.kind))
