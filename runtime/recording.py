"""``hexplore run --record DIR``: what the robot saw and did, replayable by ``hexplore replay DIR``.

Under DIR:
- ``lidar-0000.pcap``, ``lidar-0001.pcap``, ...: the VLP-16's UDP payloads as classic pcap (Ethernet/IPv4/UDP,
  data and position packets on their own ports), stamped ``epoch_s + receive stamp``; a new file once one holds
  ``rotate_bytes``;
- ``can-0000.log``, ...: both directions of the base's bus as ``candump -L`` (R = received, T = sent), rotated too;
- ``events.jsonl``: one ``{"t", "source", "kind", "detail", "severity"}`` object a line (``t`` on the runtime's
  clock, no epoch: the same time a replay of DIR reports);
- ``config.json``: the resolved settings; ``meta.json``: explorer, seed, model path + sha256, hexplore version,
  ``epoch_s`` (file stamp = epoch_s + runtime clock) and the start stamp; rewritten at ``close`` with the counters.

The caller's cost is one bounded ``deque.append`` per item (measured in tests/test_recording.py: a few
microseconds a packet); a background thread frames and writes. A full queue drops the new item and counts it
(``stats.dropped``). Disk cap (``max_total_bytes``): when the recording's files exceed it, the oldest closed lidar
files are deleted first, then the oldest closed CAN logs (``record_deleted`` events); the files being written, the
config, meta and events are never deleted, and when they alone exceed the cap recording stops
(``record_cap_reached``). Any OSError while writing (ENOSPC: ``record_disk_full``, others: ``record_error``)
stops the recording with an event; the caller never sees an exception and never waits on the disk. Events the
recorder raises itself come out of ``take_events()``.
"""
from __future__ import annotations

import collections
import errno
import hashlib
import json
import threading
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import can

from drivers.vlp16.packets import DATA_PORT, POSITION_PORT
from drivers.vlp16.pcap import PcapWriter

from .clock import Clock
from .config import to_dict
from .messages import Event, Severity

SOURCE = "recorder"
PCAP_RECORD_OVERHEAD_BYTES = 16 + 14 + 20 + 8     # pcap record header + Ethernet + IPv4 + UDP
PCAP_HEADER_BYTES = 24
POSITION_PACKET_BYTES = 512


class RecordError(ValueError):
    """A recording that cannot start (one line)."""


@dataclass
class RecorderStats:
    lidar_packets: int = 0
    can_frames: int = 0
    events: int = 0
    bytes_written: int = 0
    files_deleted: int = 0
    dropped: Counter = field(default_factory=Counter)     # by kind: queue full (writer behind)
    refused_after_stop: int = 0                           # items offered after recording stopped


def sha256_of(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def candump_line(stamp_s: float, arbitration_id: int, data: bytes, is_rx: bool, *, is_extended_id: bool = False,
                 is_remote_frame: bool = False, is_error_frame: bool = False, channel: str = "can0") -> str:
    """One ``candump -L`` line, the format python-can's CanutilsLogWriter writes (and ``canlog.read_log`` reads)."""
    if is_error_frame:
        return f"({stamp_s:f}) {channel} {0x20000000 | 0x00000080:08X}#{bytes(data).hex().upper()}\n"
    ident = f"{arbitration_id:08X}" if is_extended_id else f"{arbitration_id:03X}"
    body = "R" if is_remote_frame else bytes(data).hex().upper()
    return f"({stamp_s:f}) {channel} {ident}#{body} {'R' if is_rx else 'T'}\n"


def event_json(ev: Event) -> str:
    sev = ev.severity.name.lower() if isinstance(ev.severity, Severity) else str(ev.severity)
    return json.dumps({"t": round(float(ev.stamp_s), 6), "source": ev.source, "kind": ev.kind,
                       "detail": ev.detail, "severity": sev}, sort_keys=False) + "\n"


class _Counting:
    """A binary file that counts the bytes written through it."""

    def __init__(self, fh) -> None:
        self.fh, self.bytes = fh, 0

    def write(self, data: bytes) -> int:
        self.fh.write(data)
        self.bytes += len(data)
        return len(data)

    def flush(self) -> None:
        self.fh.flush()

    def close(self) -> None:
        self.fh.close()


class RunRecorder:
    def __init__(self, directory: str | Path, *, clock: Clock, settings=None, explorer: str = "", seed: int = 0,
                 model_path: str | Path | None = None, epoch_s: float = 0.0, rotate_bytes: int = 256 << 20,
                 max_total_bytes: int = 8 << 30, queue_items: int = 50_000, writer_period_s: float = 0.02,
                 opener: Callable = open) -> None:
        if rotate_bytes < 4096:
            raise RecordError(f"rotate_bytes must be >= 4096 (got {rotate_bytes})")
        if max_total_bytes < 2 * rotate_bytes + (1 << 20):
            raise RecordError(f"max_total_bytes must be >= 2 x rotate_bytes + 1 MiB (got {max_total_bytes})")
        if queue_items < 1:
            raise RecordError("queue_items must be >= 1")
        self.dir = Path(directory)
        self.clock, self.epoch_s = clock, float(epoch_s)
        self.rotate_bytes, self.max_total_bytes = int(rotate_bytes), int(max_total_bytes)
        self._open = opener
        self._period_s = writer_period_s
        self.stats = RecorderStats()
        self._max_items = queue_items
        self._queue: collections.deque = collections.deque()
        self._events_out: collections.deque = collections.deque()
        self._stopped = False            # no more items accepted (error, cap, close)
        self._closing = False
        self._wake = threading.Event()
        self._files: dict[str, _Counting | None] = {"lidar": None, "can": None}
        self._pcap: PcapWriter | None = None
        self._index = {"lidar": 0, "can": 0}
        self._closed_files: list[tuple[str, Path, int]] = []   # (kind, path, bytes), oldest first
        self._events_fh: _Counting | None = None
        try:
            self.dir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise RecordError(f"{self.dir}: cannot create ({exc.strerror or exc})") from None
        if any(self.dir.glob("lidar-*.pcap")) or any(self.dir.glob("can-*.log")) or (self.dir / "meta.json").exists():
            raise RecordError(f"{self.dir}: already holds a recording (choose an empty folder)")
        self.start_s = clock.now()
        model_sha = None
        if model_path is not None:
            try:
                model_sha = sha256_of(model_path)
            except OSError:
                model_sha = None
        from . import __version__
        self.meta = {"format": "hexplore-run-recording/1", "explorer": explorer, "seed": int(seed),
                     "model_path": None if model_path is None else str(model_path), "model_sha256": model_sha,
                     "hexplore_version": __version__, "epoch_s": self.epoch_s, "start_s": self.start_s,
                     "start_unix_s": self.epoch_s + self.start_s, "rotate_bytes": self.rotate_bytes,
                     "max_total_bytes": self.max_total_bytes}
        try:
            if settings is not None:
                self._write_small("config.json", json.dumps(to_dict(settings), indent=1) + "\n")
            self._write_small("meta.json", json.dumps(self.meta, indent=1) + "\n")
            self._events_fh = _Counting(self._open(self.dir / "events.jsonl", "wb"))
        except OSError as exc:
            raise RecordError(f"{self.dir}: cannot start recording ({exc.strerror or exc})") from None
        self._thread = threading.Thread(target=self._run, name="hexplore-recorder", daemon=True)
        self._thread.start()

    # --- the caller's side: cheap, never raises, never blocks ------------------------------------------------
    def _offer(self, kind: str, item: tuple) -> None:
        if self._stopped:
            self.stats.refused_after_stop += 1
            return
        if len(self._queue) >= self._max_items:
            if not self.stats.dropped[kind]:
                self._note(Event(self.clock.now(), SOURCE, "record_dropped",
                                 f"writer behind: {kind} items dropped (queue of {self._max_items} full)",
                                 Severity.WARNING))
            self.stats.dropped[kind] += 1
            return
        self._queue.append(item)

    def lidar(self, payload: bytes, stamp_s: float, port: int | None = None) -> None:
        """One UDP payload as received (``stamp_s`` on the runtime's clock), written to the port it came on
        (default: a 512-byte payload is a position packet, anything else a data packet)."""
        if port is None:
            port = POSITION_PORT if len(payload) == POSITION_PACKET_BYTES else DATA_PORT
        self._offer("lidar", ("L", payload, stamp_s, port))

    def can(self, msg: can.Message, is_rx: bool, stamp_s: float | None = None) -> None:
        """One frame seen on the bus (``is_rx``: received from the base) at ``stamp_s`` (default: clock now)."""
        t = self.clock.now() if stamp_s is None else stamp_s
        self._offer("can", ("C", t, msg.arbitration_id, bytes(msg.data), is_rx, msg.is_extended_id,
                            msg.is_remote_frame, msg.is_error_frame))

    def event(self, ev: Event) -> None:
        self._offer("event", ("E", ev))

    def take_events(self) -> list[Event]:
        out = []
        while self._events_out:
            out.append(self._events_out.popleft())
        return out

    @property
    def recording(self) -> bool:
        return not self._stopped

    def close(self, timeout_s: float = 5.0) -> None:
        """Write what is queued, close the files, rewrite meta.json with the counters. Never raises."""
        if self._closing:
            return
        self._closing = True
        self._wake.set()
        self._thread.join(timeout_s)
        self._stopped = True
        self._close_files()
        self.meta.update(stop_s=self.clock.now(), lidar_packets=self.stats.lidar_packets,
                         can_frames=self.stats.can_frames, events=self.stats.events,
                         dropped=dict(self.stats.dropped), files_deleted=self.stats.files_deleted)
        try:
            self._write_small("meta.json", json.dumps(self.meta, indent=1) + "\n")
        except OSError as exc:
            self._fail(exc, "meta.json")

    def __enter__(self) -> "RunRecorder":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # --- the writer thread -------------------------------------------------------------------------------------
    def _run(self) -> None:
        while True:
            if not self._queue:
                if self._closing:
                    return
                self._wake.wait(self._period_s)
                continue
            batch = []
            while self._queue and len(batch) < 4096:
                batch.append(self._queue.popleft())
            try:
                self._write_batch(batch)
            except OSError as exc:
                self._fail(exc, "write")
                self._queue.clear()
                return
            except Exception as exc:  # a bug in framing must stop the recording, not the robot
                self._note(Event(self.clock.now(), SOURCE, "record_error", f"{type(exc).__name__}: {exc}",
                                 Severity.ERROR))
                self._stop_and_close()
                return
            if self._stopped:
                return

    def _write_batch(self, batch: list[tuple]) -> None:
        for item in batch:
            if self._stopped:
                return
            tag = item[0]
            if tag == "L":
                _, payload, stamp, port = item
                fh = self._current("lidar")
                self._pcap.write(payload, self.epoch_s + stamp, src_port=port, dst_port=port)
                self.stats.lidar_packets += 1
            elif tag == "C":
                _, t, ident, data, is_rx, ext, rtr, err = item
                fh = self._current("can")
                fh.write(candump_line(self.epoch_s + t, ident, data, is_rx, is_extended_id=ext,
                                      is_remote_frame=rtr, is_error_frame=err).encode("ascii"))
                self.stats.can_frames += 1
            else:
                fh = self._events_fh
                fh.write(event_json(item[1]).encode("utf-8"))
                self.stats.events += 1
            if fh.bytes >= self.rotate_bytes and tag != "E":
                self._rotate("lidar" if tag == "L" else "can")
                self._enforce_cap()
        if self._stopped:
            return
        for fh in (*self._files.values(), self._events_fh):
            if fh is not None:
                fh.flush()
        self._enforce_cap()

    def _current(self, kind: str) -> _Counting:
        fh = self._files[kind]
        if fh is None:
            name = f"{kind}-{self._index[kind]:04d}." + ("pcap" if kind == "lidar" else "log")
            fh = _Counting(self._open(self.dir / name, "wb"))
            self._files[kind] = fh
            if kind == "lidar":
                self._pcap = PcapWriter(fh)
        return fh

    def _rotate(self, kind: str) -> None:
        fh = self._files[kind]
        fh.close()
        name = f"{kind}-{self._index[kind]:04d}." + ("pcap" if kind == "lidar" else "log")
        self._closed_files.append((kind, self.dir / name, fh.bytes))
        self.stats.bytes_written += fh.bytes
        self._files[kind] = None
        self._index[kind] += 1

    def total_bytes(self) -> int:
        current = sum(f.bytes for f in self._files.values() if f is not None)
        small = self._events_fh.bytes if self._events_fh is not None else 0
        return sum(b for _, _, b in self._closed_files) + current + small

    def _enforce_cap(self) -> None:
        while self.total_bytes() > self.max_total_bytes:
            victim = next((f for f in self._closed_files if f[0] == "lidar"), None) or \
                next(iter(self._closed_files), None)
            if victim is None:
                self._note(Event(self.clock.now(), SOURCE, "record_cap_reached",
                                 f"the open files alone exceed max_total_bytes {self.max_total_bytes}; "
                                 "recording stopped", Severity.WARNING))
                self._stop_and_close()
                return
            self._closed_files.remove(victim)
            try:
                victim[1].unlink()
            except FileNotFoundError:
                pass
            self.stats.files_deleted += 1
            self._note(Event(self.clock.now(), SOURCE, "record_deleted",
                             f"{victim[1].name} ({victim[2]} B) deleted to stay under {self.max_total_bytes} B",
                             Severity.INFO))

    # --- failure -----------------------------------------------------------------------------------------------
    def _fail(self, exc: OSError, where: str) -> None:
        full = exc.errno == errno.ENOSPC
        kind = "record_disk_full" if full else "record_error"
        self._note(Event(self.clock.now(), SOURCE, kind, f"{where}: {exc.strerror or exc}; recording stopped",
                         Severity.ERROR))
        self._stop_and_close()

    def _note(self, ev: Event) -> None:
        self._events_out.append(ev)

    def _stop_and_close(self) -> None:
        self._stopped = True
        self._close_files()

    def _close_files(self) -> None:
        for kind, fh in list(self._files.items()):
            if fh is not None:
                try:
                    fh.close()
                except OSError:
                    pass
                self.stats.bytes_written += fh.bytes
                self._files[kind] = None
        if self._events_fh is not None:
            try:
                self._events_fh.close()
            except OSError:
                pass

    def _write_small(self, name: str, text: str) -> None:
        fh = self._open(self.dir / name, "wb")
        try:
            fh.write(text.encode("utf-8"))
        finally:
            fh.close()


class RecordingCanBus:
    """A python-can bus whose every frame is also recorded: ``recv`` logs what arrived (R), ``send`` what went out
    (T, only once the bus took it), both stamped by the recorder's injected clock. Everything else is the bus's."""

    def __init__(self, bus: can.BusABC, recorder: RunRecorder) -> None:
        self.bus, self.recorder = bus, recorder

    def recv(self, timeout: float | None = None) -> can.Message | None:
        msg = self.bus.recv(timeout=timeout)
        if msg is not None:
            self.recorder.can(msg, True)
        return msg

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.bus.send(msg, timeout=timeout)
        self.recorder.can(msg, False)

    def shutdown(self) -> None:
        self.bus.shutdown()

    def __getattr__(self, name: str):
        return getattr(self.bus, name)

    def __enter__(self) -> "RecordingCanBus":
        return self

    def __exit__(self, *exc) -> None:
        self.shutdown()
