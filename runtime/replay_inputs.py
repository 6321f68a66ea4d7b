"""The inputs of a replay as time-ordered streams on one integer-microsecond timeline.

Both captures carry Unix-like stamps (pcap record time, candump ``(t)``); a replay subtracts one origin from both
(the recording's ``epoch_s`` when meta.json has one, else the earliest first stamp of the two), rounds to whole
microseconds (pcap's resolution; float seconds near 1.7e9 are only good to 0.24 us, so comparing them to a tick
would flip) and hands each item over on the first tick at or after it. Streams read lazily, file by file, so an
hours-long recording is never held in memory. Bad input is counted and skipped, never raised: a truncated or
corrupt pcap tail (``truncated_files`` / ``corrupt_files``), records on other ports, undecodable candump lines
(``bad_lines`` with their numbers), stamps that go backwards (``out_of_order``: delivered at once).
"""
from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

import can

from drivers.scout import codec as c
from drivers.scout.canlog import LogError, LogProblem, read_log
from drivers.vlp16.pcap import PcapError, PcapReader

US = 1_000_000
MAX_BAD_LINES_LISTED = 20


class ReplayInputError(ValueError):
    """Inputs that cannot be replayed at all (one line)."""


def to_us(stamp_s: float, origin_s: float) -> int:
    return int(round((stamp_s - origin_s) * US))


@dataclass
class LidarStats:
    files: list[str] = field(default_factory=list)
    data_packets: int = 0
    position_packets: int = 0
    other_port: int = 0
    truncated_files: list[str] = field(default_factory=list)
    corrupt_files: list[str] = field(default_factory=list)
    unreadable_files: list[str] = field(default_factory=list)
    skipped: Counter = field(default_factory=Counter)      # PcapReader's per-reason counts (non-UDP, fragments...)
    out_of_order: int = 0


@dataclass
class CanStats:
    files: list[str] = field(default_factory=list)
    frames_rx: int = 0                  # delivered to the runtime
    frames_tx_recorded: int = 0         # the recorded run's own sends: not replayed (the runtime makes its own)
    bad_lines: int = 0
    bad_line_list: list[str] = field(default_factory=list)    # "file:line reason", the first few
    out_of_order: int = 0
    synthetic: bool = False             # no CAN log: a stationary base was synthesised


def first_stamp_pcap(paths: list[Path], ports: tuple[int, ...] | None = None) -> float | None:
    """The first UDP record's stamp (to or from one of ``ports``, when given); None when there is none."""
    for p in paths:
        try:
            for rec in PcapReader(p):
                if ports is None or rec.dst_port in ports or rec.src_port in ports:
                    return rec.stamp_s
        except (PcapError, OSError):
            continue
    return None


def first_stamp_can(paths: list[Path]) -> float | None:
    for p in paths:
        try:
            for item in read_log(p):
                if isinstance(item, can.Message):
                    return item.timestamp
        except (LogError, OSError):
            continue
    return None


def check_readable(pcaps: list[Path], logs: list[Path]) -> None:
    """Refuse up front what cannot be read at all (a file that is not a capture or not a log)."""
    for p in pcaps:
        try:
            PcapReader(p)
        except PcapError as exc:
            raise ReplayInputError(str(exc)) from None
        except OSError as exc:
            raise ReplayInputError(f"{p}: {exc.strerror or exc}") from None
    for p in logs:
        try:
            read_log(p)
        except LogError as exc:
            raise ReplayInputError(str(exc)) from None


def lidar_stream(paths: list[Path], origin_s: float, ports: tuple[int, int], stats: LidarStats
                 ) -> Iterator[tuple[int, bytes, int]]:
    """(stamp_us, payload, port) of every data / position datagram, files in order."""
    data_port, position_port = ports
    last = -math.inf
    for p in paths:
        stats.files.append(p.name)
        try:
            reader = PcapReader(p)
            for rec in reader:
                port = rec.dst_port if rec.dst_port in ports else rec.src_port
                if port not in ports:
                    stats.other_port += 1
                    continue
                t = last = not_before(to_us(rec.stamp_s, origin_s), last, stats)
                if port == position_port:
                    stats.position_packets += 1
                else:
                    stats.data_packets += 1
                yield t, rec.payload, port
        except (PcapError, OSError):
            stats.unreadable_files.append(p.name)
            continue
        if reader.truncated:
            stats.truncated_files.append(p.name)
        if reader.corrupt:
            stats.corrupt_files.append(p.name)
        stats.skipped.update({k: v for k, v in reader.stats.items() if k.startswith("skipped")})


def not_before(t: int, last: int, stats) -> int:
    """A stamp that went back in time is counted (``stats.out_of_order``) and held at the last one: the streams
    stay in order."""
    if t < last:
        stats.out_of_order += 1
        return last
    return t


def can_stream(paths: list[Path], origin_s: float, stats: CanStats) -> Iterator[tuple[int, can.Message]]:
    """(stamp_us, frame) of every received (R) frame of the logs, in order; the rest counted."""
    last = -math.inf
    for p in paths:
        stats.files.append(p.name)
        try:
            for item in read_log(p):
                if isinstance(item, LogProblem):
                    stats.bad_lines += 1
                    if len(stats.bad_line_list) < MAX_BAD_LINES_LISTED:
                        stats.bad_line_list.append(f"{p.name}:{item.line} {item.reason}")
                    continue
                if not item.is_rx:
                    stats.frames_tx_recorded += 1
                    continue
                t = last = not_before(to_us(item.timestamp, origin_s), last, stats)
                stats.frames_rx += 1
                yield t, item
        except LogError as exc:
            stats.bad_lines += 1
            if len(stats.bad_line_list) < MAX_BAD_LINES_LISTED:
                stats.bad_line_list.append(f"{p.name}: {exc}")


class StationaryBase:
    """A Scout that reports CAN mode, a normal vehicle state, zero velocity and constant odometers, at the
    manual's rates (0x211 10 Hz; 0x221, 0x311 50 Hz) from ``start_us``: a capture without a CAN log replays as a
    robot standing at the origin, and the driver's freshness checks pass."""

    PERIODS_US = ((c.SYSTEM_STATE, 100_000), (c.MOTION_STATE, 20_000), (c.ODOMETRY, 20_000))

    def __init__(self, start_us: int, odometers_m: tuple[float, float] = (1000.0, 1000.0)) -> None:
        self.codec = c.ScoutCodec()
        self.odometers_m = odometers_m
        self._count = 0
        self._next = {fid: start_us for fid, _ in self.PERIODS_US}

    def frames_until(self, now_us: int) -> list[can.Message]:
        out = []
        for fid, period in self.PERIODS_US:
            while self._next[fid] <= now_us:
                out.append(self._frame(fid, self._next[fid] / US))
                self._next[fid] += period
        return out

    def _frame(self, fid: int, t_s: float) -> can.Message:
        if fid == c.SYSTEM_STATE:
            self._count = (self._count + 1) % 256
            signals = {"vehicle_state": c.VEHICLE_NORMAL, "control_mode": c.MODE_CAN, "battery_voltage_v": 25.6,
                       "fault_code": 0, "count": self._count}
        elif fid == c.MOTION_STATE:
            signals = {"linear_velocity_mps": 0.0, "angular_velocity_radps": 0.0}
        else:
            signals = {"left_odometer_m": self.odometers_m[0], "right_odometer_m": self.odometers_m[1]}
        msg = self.codec.encode(fid, signals, timestamp=t_s)
        msg.is_rx = True
        return msg


class Lookahead:
    """An iterator of (stamp_us, ...) with its next item visible; ``until(now_us)`` takes every item due."""

    def __init__(self, it: Iterator[tuple]) -> None:
        self._it = it
        self._next = next(it, None)

    @property
    def exhausted(self) -> bool:
        return self._next is None

    @property
    def next_us(self) -> int | None:
        return None if self._next is None else self._next[0]

    def until(self, now_us: int) -> list[tuple]:
        out = []
        while self._next is not None and self._next[0] <= now_us:
            out.append(self._next)
            self._next = next(self._it, None)
        return out
