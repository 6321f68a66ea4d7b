"""The realtime simulator's side channel on loopback UDP: planar scans (``--sensor scan2d``) and, for the
``--localization truth`` ablation, the true pose in ``odom``. Packets mode never uses it for the lidar: VLP-16 bytes
go over their own socket exactly as the sensor sends them.

One datagram is one message, little-endian, no pickle:

    header  "<4sBBHId"  magic b"HXSL", version 1, kind (1 scan, 2 pose), n (beams; 0 for a pose), seq, stamp_s
    scan    f64 max_range_m, u8 has_t, then n f64 angles_rad, n f64 ranges_m (NaN = no valid return),
            [n f64 t_s if has_t], ceil(n / 8) bytes of the no_return bitmask (little bit order)
    pose    f64 x_m, y_m, yaw_rad

A 720-beam scan is about 17 KB, well under the 64 KB datagram limit; float64 keeps a scan bit-identical to the one
the lock-step loop hands over in-process. A malformed datagram is counted by reason and skipped.
"""
from __future__ import annotations

import socket
import struct
from collections import Counter

import numpy as np

from runtime.messages import PlanarScan, Pose2D

MAGIC = b"HXSL"
VERSION = 1
KIND_SCAN, KIND_POSE = 1, 2
_HEADER = struct.Struct("<4sBBHId")
_SCAN_HEAD = struct.Struct("<dB")
_POSE = struct.Struct("<ddd")
MAX_DATAGRAM = 65507
MAX_BEAMS = (MAX_DATAGRAM - _HEADER.size - _SCAN_HEAD.size) * 8 // (3 * 64 + 1)
SO_RXQ_OVFL = 40                  # Linux; Python's socket module does not export it
_ANC_SIZE = socket.CMSG_SPACE(4)


class LinkError(ValueError):
    """A datagram that is not a valid link message; ``reason`` is the counter it lands in."""

    def __init__(self, reason: str, detail: str = "") -> None:
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason = reason


def encode_scan(scan: PlanarScan, seq: int) -> bytes:
    n = int(scan.angles_rad.size)
    if n > MAX_BEAMS:
        raise ValueError(f"{n} beams do not fit one datagram (at most {MAX_BEAMS})")
    parts = [_HEADER.pack(MAGIC, VERSION, KIND_SCAN, n, seq & 0xFFFFFFFF, scan.stamp_s),
             _SCAN_HEAD.pack(scan.max_range_m, scan.t_s is not None),
             np.ascontiguousarray(scan.angles_rad, "<f8").tobytes(),
             np.ascontiguousarray(scan.ranges_m, "<f8").tobytes()]
    if scan.t_s is not None:
        parts.append(np.ascontiguousarray(scan.t_s, "<f8").tobytes())
    parts.append(np.packbits(np.asarray(scan.no_return, bool), bitorder="little").tobytes())
    return b"".join(parts)


def encode_pose(pose: Pose2D, seq: int) -> bytes:
    return (_HEADER.pack(MAGIC, VERSION, KIND_POSE, 0, seq & 0xFFFFFFFF, pose.stamp_s)
            + _POSE.pack(pose.x_m, pose.y_m, pose.yaw_rad))


def decode(data: bytes) -> tuple[int, PlanarScan | Pose2D]:
    """(seq, message) of one datagram, or LinkError naming why not."""
    if len(data) < _HEADER.size:
        raise LinkError("short", f"{len(data)} bytes")
    magic, version, kind, n, seq, stamp = _HEADER.unpack_from(data)
    if magic != MAGIC:
        raise LinkError("bad_magic")
    if version != VERSION:
        raise LinkError("bad_version", str(version))
    if not np.isfinite(stamp):
        raise LinkError("bad_stamp")
    body = memoryview(data)[_HEADER.size:]
    if kind == KIND_POSE:
        if len(body) != _POSE.size:
            raise LinkError("bad_length", f"pose body {len(body)} bytes")
        x, y, yaw = _POSE.unpack(body)
        if not np.all(np.isfinite((x, y, yaw))):
            raise LinkError("bad_pose")
        return seq, Pose2D(stamp, x, y, yaw)
    if kind != KIND_SCAN:
        raise LinkError("bad_kind", str(kind))
    return seq, _decode_scan(body, n, stamp)


def _decode_scan(body: memoryview, n: int, stamp: float) -> PlanarScan:
    if len(body) < _SCAN_HEAD.size:
        raise LinkError("bad_length", "scan without its head")
    max_range, has_t = _SCAN_HEAD.unpack_from(body)
    if has_t > 1:
        raise LinkError("bad_flag", f"has_t={has_t}")
    arrays = 3 if has_t else 2
    want = _SCAN_HEAD.size + arrays * 8 * n + (n + 7) // 8
    if len(body) != want:
        raise LinkError("bad_length", f"scan of {n} beams needs {want} body bytes, got {len(body)}")
    if n == 0 or not max_range > 0:
        raise LinkError("bad_scan", f"n={n}, max_range_m={max_range}")
    floats = np.frombuffer(body, "<f8", count=arrays * n, offset=_SCAN_HEAD.size).reshape(arrays, n)
    angles, ranges = floats[0].astype(np.float64), floats[1].astype(np.float64)
    if not np.all(np.isfinite(angles)):
        raise LinkError("bad_angles")
    t_s = floats[2].astype(np.float64) if has_t else None
    bits = np.frombuffer(body, np.uint8, offset=_SCAN_HEAD.size + arrays * 8 * n)
    no_return = np.unpackbits(bits, count=n, bitorder="little").astype(bool)
    return PlanarScan(stamp_s=stamp, angles_rad=angles, ranges_m=ranges, no_return=no_return, max_range_m=max_range,
                      t_s=t_s)


class LinkSender:
    """Sends link messages to ``127.0.0.1:port``. Nobody listening is not an error (the runtime may not have
    started yet, or has ended): refusals are counted in ``stats``."""

    def __init__(self, port: int, host: str = "127.0.0.1") -> None:
        self.address = (host, port)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.stats: Counter[str] = Counter()
        self._seq = 0

    def send_scan(self, scan: PlanarScan) -> None:
        self._send(encode_scan(scan, self._seq), "scans")

    def send_pose(self, pose: Pose2D) -> None:
        self._send(encode_pose(pose, self._seq), "poses")

    def _send(self, data: bytes, kind: str) -> None:
        self._seq += 1
        try:
            self.sock.sendto(data, self.address)
            self.stats[f"{kind}_sent"] += 1
        except ConnectionRefusedError:      # loopback ICMP port unreachable from an earlier datagram
            self.stats["refused"] += 1
        except OSError as exc:              # ENOBUFS and friends: count, keep running
            self.stats[f"send_error_{exc.errno}"] += 1

    def close(self) -> None:
        self.sock.close()


class LinkReceiver:
    """The runtime's end: a non-blocking socket on ``127.0.0.1`` (port 0 picks one; see ``port``). ``read()`` is
    a ``ScanSource`` (the scans ready now); poses wait in ``take_poses()``. ``stats`` counts what arrived, what was
    rejected and why, sequence gaps (``missing``, lost datagrams) and the kernel's drop counter."""

    def __init__(self, port: int = 0, host: str = "127.0.0.1", rcvbuf_bytes: int = 8 << 20) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf_bytes)
            try:
                self.sock.setsockopt(socket.SOL_SOCKET, SO_RXQ_OVFL, 1)
            except OSError:
                pass
            self.sock.bind((host, port))
        except OSError:
            self.sock.close()
            raise
        self.sock.setblocking(False)
        self.port = self.sock.getsockname()[1]
        self.stats: Counter[str] = Counter(kernel_drops=0, missing=0)
        self._poses: list[Pose2D] = []
        self._last_seq: int | None = None

    def read(self) -> list[PlanarScan]:
        scans: list[PlanarScan] = []
        while True:
            try:
                data, anc, flags, _ = self.sock.recvmsg(MAX_DATAGRAM + 1, _ANC_SIZE)
            except (BlockingIOError, InterruptedError):
                return scans
            for level, kind, value in anc:
                if level == socket.SOL_SOCKET and kind == SO_RXQ_OVFL and len(value) >= 4:
                    self.stats["kernel_drops"] = struct.unpack("I", value[:4])[0]
            if flags & socket.MSG_TRUNC:
                self.stats["rejected_truncated"] += 1
                continue
            try:
                seq, msg = decode(data)
            except LinkError as exc:
                self.stats[f"rejected_{exc.reason}"] += 1
                continue
            self._note_seq(seq)
            if isinstance(msg, PlanarScan):
                self.stats["scans"] += 1
                scans.append(msg)
            else:
                self.stats["poses"] += 1
                self._poses.append(msg)

    def _note_seq(self, seq: int) -> None:
        if self._last_seq is not None:
            gap = (seq - self._last_seq) & 0xFFFFFFFF
            if 1 < gap < 1 << 31:
                self.stats["missing"] += gap - 1
        self._last_seq = seq

    def take_poses(self) -> list[Pose2D]:
        out, self._poses = self._poses, []
        return out

    def close(self) -> None:
        self.sock.close()
