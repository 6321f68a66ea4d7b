"""Where packets come from: a real UDP socket pair, an in-process queue (the lock-step simulator), or a capture.

All three hand out ``Packet`` lists through ``read(max_packets, timeout_s)``, so the front end that decodes them
does not know which one it is fed by.
"""
from __future__ import annotations

import collections
import heapq
import select
import socket
import struct
import threading
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterable, Protocol

from runtime.clock import Clock, MonotonicClock

from .packets import DATA_PORT, POSITION_PORT

# Linux values; Python's socket module does not export them.
SO_TIMESTAMPNS = 35
SO_RXQ_OVFL = 40
SO_RCVBUFFORCE = 33
_MAX_DATAGRAM = 2048
_ANC_SIZE = socket.CMSG_SPACE(16) + socket.CMSG_SPACE(4)


@dataclass(frozen=True)
class Packet:
    """One UDP payload as received. ``stamp_s`` is host receive time on the injected clock."""
    stamp_s: float
    payload: bytes
    port: int            # the local port it arrived on (2368 data, 8308 position by default)


class PacketSource(Protocol):
    def read(self, max_packets: int, timeout_s: float) -> list[Packet]: ...
    def close(self) -> None: ...


class QueueSource:
    """An in-process packet queue with the UDP source's interface. ``push`` may be called from another thread;
    a full queue drops the oldest packet and counts it (``stats['dropped_full']``), as a socket buffer would."""

    def __init__(self, max_packets: int = 100_000) -> None:
        self._queue: collections.deque[Packet] = collections.deque()
        self._max = max_packets
        self._cond = threading.Condition()
        self._closed = False
        self.stats: Counter[str] = Counter()

    def push(self, payload: bytes, stamp_s: float, port: int = DATA_PORT) -> None:
        with self._cond:
            if len(self._queue) >= self._max:
                self._queue.popleft()
                self.stats["dropped_full"] += 1
            self._queue.append(Packet(stamp_s, bytes(payload), port))
            self.stats["pushed"] += 1
            self._cond.notify()

    def read(self, max_packets: int, timeout_s: float) -> list[Packet]:
        with self._cond:
            if not self._queue and timeout_s > 0 and not self._closed:
                self._cond.wait(timeout_s)
            n = min(max_packets, len(self._queue))
            return [self._queue.popleft() for _ in range(n)]

    def __len__(self) -> int:
        return len(self._queue)

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._cond.notify_all()


class UdpSource:
    """The sensor's two UDP streams on real sockets.

    Each socket gets a large receive buffer (``SO_RCVBUFFORCE`` when permitted, else ``SO_RCVBUF``, capped by
    net.core.rmem_max; the granted size is in ``rcvbuf_bytes``), kernel receive timestamps (``SO_TIMESTAMPNS``,
    converted from the realtime clock to the injected monotonic clock at read time, so a late read does not make
    packets look late) and the kernel's drop counter (``SO_RXQ_OVFL``, in ``stats['kernel_drops']``). Port 0 picks
    an ephemeral port (tests); ``ports`` holds the bound ones. ``position_port=None`` opens only the data socket.
    """

    def __init__(self, bind_address: str = "127.0.0.1", data_port: int = DATA_PORT,
                 position_port: int | None = POSITION_PORT, rcvbuf_bytes: int = 8 << 20,
                 clock: Clock | None = None, realtime: Callable[[], float] = time.time) -> None:
        self.clock = clock or MonotonicClock()
        self._realtime = realtime
        self.stats: Counter[str] = Counter()
        self.kernel_timestamps = True
        self._sockets: list[socket.socket] = []
        self._drops: dict[int, int] = {}
        try:
            for port in (data_port, position_port):
                if port is not None:
                    self._sockets.append(self._open(bind_address, port, rcvbuf_bytes))
        except OSError:
            self.close()
            raise
        self.ports = [s.getsockname()[1] for s in self._sockets]
        self.data_port = self.ports[0]
        self.position_port = self.ports[1] if len(self.ports) > 1 else None
        self.rcvbuf_bytes = self._sockets[0].getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)

    def _open(self, address: str, port: int, rcvbuf: int) -> socket.socket:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        for opt in (SO_RCVBUFFORCE, socket.SO_RCVBUF):
            try:
                s.setsockopt(socket.SOL_SOCKET, opt, rcvbuf)
                break
            except OSError:
                continue
        for opt, name in ((SO_TIMESTAMPNS, "kernel_timestamps"), (SO_RXQ_OVFL, "drop_counter")):
            try:
                s.setsockopt(socket.SOL_SOCKET, opt, 1)
            except OSError:
                if opt == SO_TIMESTAMPNS:
                    self.kernel_timestamps = False
        s.bind((address, port))
        s.setblocking(False)
        return s

    def read(self, max_packets: int, timeout_s: float) -> list[Packet]:
        """Up to ``max_packets`` packets, waiting at most ``timeout_s`` for the first one."""
        if not self._sockets:
            return []
        ready, _, _ = select.select(self._sockets, [], [], max(0.0, timeout_s))
        # one offset from the realtime clock (the kernel's stamps) to the injected one per read: per packet, a
        # preemption between the two clock reads would shift stamps by milliseconds and could reorder packets
        offset = self.clock.now() - self._realtime()
        batches: list[list[Packet]] = []
        budget = max_packets
        for sock in ready:
            batches.append(self._drain(sock, budget, offset))
            budget -= len(batches[-1])
        out = batches[0] if len(batches) == 1 else \
            list(heapq.merge(*batches, key=lambda p: p.stamp_s))    # both streams by time, each in arrival order
        now = self.clock.now()                  # a realtime-clock step must not put a packet in the future
        if out and out[-1].stamp_s > now:
            out = [p if p.stamp_s <= now else Packet(now, p.payload, p.port) for p in out]
        return out

    def _drain(self, sock: socket.socket, budget: int, offset_s: float) -> list[Packet]:
        out: list[Packet] = []
        port = sock.getsockname()[1]
        while len(out) < budget:
            try:
                data, anc, flags, _ = sock.recvmsg(_MAX_DATAGRAM, _ANC_SIZE)
            except (BlockingIOError, InterruptedError):
                break
            stamp = None
            for level, kind, value in anc:
                if level != socket.SOL_SOCKET:
                    continue
                if kind == SO_TIMESTAMPNS and len(value) >= 16:
                    sec, nsec = struct.unpack("qq", value[:16])
                    stamp = sec + nsec * 1e-9 + offset_s
                elif kind == SO_RXQ_OVFL and len(value) >= 4:
                    self._note_drops(port, struct.unpack("I", value[:4])[0])
            if stamp is None:                    # no kernel stamp: the time it was read
                stamp = self.clock.now()
            if flags & socket.MSG_TRUNC:
                self.stats["truncated"] += 1
                continue
            self.stats["received"] += 1
            out.append(Packet(stamp, data, port))
        return out

    def _note_drops(self, port: int, total: int) -> None:
        """SO_RXQ_OVFL reports the socket's cumulative drop count; keep the sum over sockets."""
        self._drops[port] = total
        self.stats["kernel_drops"] = sum(self._drops.values())

    def close(self) -> None:
        for s in self._sockets:
            s.close()
        self._sockets = []

    def __enter__(self) -> "UdpSource":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class PcapSource:
    """A capture as a packet source: packets in file order, stamped with the capture's own time (no pacing).

    Only UDP datagrams to (or from) the given ports are kept; ``Packet.port`` is the matching port."""

    def __init__(self, path: str | Path, data_port: int = DATA_PORT, position_port: int = POSITION_PORT) -> None:
        from .pcap import PcapReader
        self.reader = PcapReader(path)
        self._ports = (data_port, position_port)
        self._iter = iter(self.reader)
        self.stats: Counter[str] = Counter()

    def read(self, max_packets: int, timeout_s: float = 0.0) -> list[Packet]:
        out: list[Packet] = []
        for rec in self._iter:
            port = rec.dst_port if rec.dst_port in self._ports else rec.src_port
            if port not in self._ports:
                self.stats["skipped_other_port"] += 1
                continue
            out.append(Packet(rec.stamp_s, rec.payload, port))
            if len(out) >= max_packets:
                break
        return out

    def close(self) -> None:
        self._iter = iter(())


def read_all(source: PacketSource, batch: int = 1000) -> Iterable[list[Packet]]:
    """Batches from a finite source until it runs dry (a read that returns nothing)."""
    while chunk := source.read(batch, 0.0):
        yield chunk
