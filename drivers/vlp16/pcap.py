"""Packet captures: a reader for classic libpcap and pcapng (Ethernet, 802.1Q, Linux SLL/SLL2, raw IPv4, BSD
loopback; IPv4/UDP kept, other traffic counted and skipped) and a classic-pcap writer (Ethernet/IPv4/UDP).

The reader streams the file and never raises on its contents once the file is known to be a capture: a record cut
short at the end sets ``truncated``; a record header that cannot be right (longer than any snapshot) stops the read
as ``corrupt``. Only a file that is not a capture at all raises ``PcapError``.
"""
from __future__ import annotations

import ipaddress
import struct
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO, Iterator

MAX_RECORD_BYTES = 262_144          # libpcap's largest snapshot length
LINKTYPE_NULL, LINKTYPE_ETHERNET, LINKTYPE_RAW, LINKTYPE_LINUX_SLL, LINKTYPE_IPV4, LINKTYPE_LINUX_SLL2 = (
    0, 1, 101, 113, 228, 276)
_CLASSIC_MAGIC = {b"\xd4\xc3\xb2\xa1": ("<", 1e-6), b"\xa1\xb2\xc3\xd4": (">", 1e-6),
                  b"\x4d\x3c\xb2\xa1": ("<", 1e-9), b"\xa1\xb2\x3c\x4d": (">", 1e-9)}
_PCAPNG_SHB = b"\x0a\x0d\x0d\x0a"
_ETHERTYPE_IPV4, _VLAN_TAGS = 0x0800, (0x8100, 0x88A8, 0x9100)


class PcapError(Exception):
    """The file is not a packet capture we can read (one-line message)."""


@dataclass(frozen=True)
class UdpRecord:
    stamp_s: float        # capture timestamp (host clock of the recording machine)
    payload: bytes
    src_ip: str
    dst_ip: str
    src_port: int
    dst_port: int


class PcapReader:
    """Iterate the IPv4/UDP datagrams of a capture. ``stats`` counts records and skips by reason."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.stats: Counter[str] = Counter()
        self.truncated = False
        self.corrupt = False
        self.format = ""
        with self.path.open("rb") as fh:     # OSError (missing, unreadable) goes to the caller as is
            head = fh.read(4)
        if head in _CLASSIC_MAGIC:
            self.format = "pcap"
        elif head == _PCAPNG_SHB:
            self.format = "pcapng"
        else:
            raise PcapError(f"{self.path}: not a pcap or pcapng capture")

    def __iter__(self) -> Iterator[UdpRecord]:
        with self.path.open("rb") as fh:
            frames = self._classic(fh) if self.format == "pcap" else self._pcapng(fh)
            for stamp, link, frame in frames:
                self.stats["records"] += 1
                rec = self._udp(stamp, link, frame)
                if rec is not None:
                    self.stats["udp"] += 1
                    yield rec

    # -- framing ------------------------------------------------------------------------------------------------
    def _read(self, fh: BinaryIO, n: int) -> bytes | None:
        data = fh.read(n)
        if len(data) < n:
            if data:
                self.truncated = True
            return None
        return data

    def _classic(self, fh: BinaryIO) -> Iterator[tuple[float, int, bytes]]:
        header = fh.read(24)
        if len(header) < 24:
            self.truncated = True
            return
        endian, unit = _CLASSIC_MAGIC[header[:4]]
        link = struct.unpack(endian + "I", header[20:24])[0] & 0x0FFFFFFF
        rec = struct.Struct(endian + "IIII")
        while (head := self._read(fh, 16)) is not None:
            sec, frac, caplen, _ = rec.unpack(head)
            if caplen > MAX_RECORD_BYTES:
                self.corrupt = True
                return
            data = self._read(fh, caplen)
            if data is None:
                self.truncated = True
                return
            yield sec + frac * unit, link, data

    def _pcapng(self, fh: BinaryIO) -> Iterator[tuple[float, int, bytes]]:
        endian = "<"
        interfaces: list[tuple[int, float]] = []       # (link type, seconds per timestamp unit)
        while (head := self._read(fh, 8)) is not None:
            if head[:4] == _PCAPNG_SHB:
                bom = self._read(fh, 4)
                if bom is None:
                    return
                endian = "<" if bom == b"\x4d\x3c\x2b\x1a" else ">"
                interfaces = []
                length = struct.unpack(endian + "I", head[4:8])[0]
                body_len = length - 12
                body = b""
            else:
                btype, length = struct.unpack(endian + "II", head)
                body_len = length - 8
            if length < 12 or length % 4 or length > MAX_RECORD_BYTES + 64:
                self.corrupt = True
                return
            body = self._read(fh, body_len)
            if body is None:
                self.truncated = True
                return
            if head[:4] == _PCAPNG_SHB:
                continue
            if btype == 1:                              # interface description
                interfaces.append((struct.unpack(endian + "H", body[:2])[0], self._tsresol(body[8:-4], endian)))
            elif btype == 6 and len(body) >= 24:        # enhanced packet
                iface, hi, lo, caplen = struct.unpack(endian + "IIII", body[:16])
                if iface >= len(interfaces) or 20 + caplen > len(body):
                    self.stats["skipped_bad_block"] += 1
                    continue
                link, unit = interfaces[iface]
                yield ((hi << 32) | lo) * unit, link, body[20:20 + caplen]
            elif btype == 3 and interfaces:             # simple packet: no timestamp
                orig = struct.unpack(endian + "I", body[:4])[0]
                yield 0.0, interfaces[0][0], body[4:min(4 + orig, len(body) - 4)]

    @staticmethod
    def _tsresol(options: bytes, endian: str) -> float:
        """The if_tsresol option (code 9) of an interface block, default microseconds."""
        i = 0
        while i + 4 <= len(options):
            code, size = struct.unpack(endian + "HH", options[i:i + 4])
            if code == 0:
                break
            if code == 9 and size >= 1 and i + 4 < len(options):
                v = options[i + 4]
                return 2.0 ** -(v & 0x7F) if v & 0x80 else 10.0 ** -v
            i += 4 + ((size + 3) & ~3)
        return 1e-6

    # -- decapsulation ------------------------------------------------------------------------------------------
    def _udp(self, stamp: float, link: int, frame: bytes) -> UdpRecord | None:
        ip = self._ipv4_of(link, frame)
        if ip is None:
            return None
        if len(ip) < 20 or ip[0] >> 4 != 4:
            self.stats["skipped_not_ipv4"] += 1
            return None
        ihl = (ip[0] & 0x0F) * 4
        total = struct.unpack("!H", ip[2:4])[0]
        if ip[9] != 17:
            self.stats["skipped_not_udp"] += 1
            return None
        if struct.unpack("!H", ip[6:8])[0] & 0x3FFF:      # more-fragments flag or an offset
            self.stats["skipped_fragment"] += 1
            return None
        udp = ip[ihl:min(total, len(ip))]
        if ihl < 20 or len(udp) < 8:
            self.stats["skipped_malformed_ip"] += 1
            return None
        sport, dport, ulen = struct.unpack("!HHH", udp[:6])
        if ulen < 8 or ulen > len(udp):
            self.stats["skipped_snapped_udp"] += 1
            return None
        return UdpRecord(stamp, bytes(udp[8:ulen]), _ip(ip[12:16]), _ip(ip[16:20]), sport, dport)

    def _ipv4_of(self, link: int, frame: bytes) -> bytes | None:
        if link == LINKTYPE_ETHERNET:
            offset, ethertype = 14, struct.unpack("!H", frame[12:14])[0] if len(frame) >= 14 else -1
            while ethertype in _VLAN_TAGS and len(frame) >= offset + 4:
                ethertype = struct.unpack("!H", frame[offset + 2:offset + 4])[0]
                offset += 4
        elif link == LINKTYPE_LINUX_SLL:
            offset, ethertype = 16, struct.unpack("!H", frame[14:16])[0] if len(frame) >= 16 else -1
        elif link == LINKTYPE_LINUX_SLL2:
            offset, ethertype = 20, struct.unpack("!H", frame[0:2])[0] if len(frame) >= 20 else -1
        elif link in (LINKTYPE_RAW, LINKTYPE_IPV4):
            offset, ethertype = 0, _ETHERTYPE_IPV4
        elif link == LINKTYPE_NULL:
            family = struct.unpack("<I", frame[:4])[0] if len(frame) >= 4 else -1
            offset, ethertype = 4, _ETHERTYPE_IPV4 if family == 2 or family == 0x02000000 else -1
        else:
            self.stats["skipped_link_type"] += 1
            return None
        if ethertype != _ETHERTYPE_IPV4:
            self.stats["skipped_not_ipv4"] += 1
            return None
        return frame[offset:]


def _ip(raw: bytes) -> str:
    return ".".join(str(b) for b in raw)


class PcapWriter:
    """Write UDP payloads as a classic little-endian pcap (microsecond stamps) of Ethernet/IPv4/UDP frames.

    Defaults are the sensor's: 192.168.1.201 broadcasting to 255.255.255.255, port 2368 (position packets: pass
    ``dst_port=8308``/``src_port=8308`` per record). The IPv4 header checksum is filled in; UDP has none (0)."""

    _ETH = bytes.fromhex("ffffffffffff" "607688000000" "0800")   # broadcast from a Velodyne-OUI address

    def __init__(self, target: str | Path | BinaryIO, src: tuple[str, int] = ("192.168.1.201", 2368),
                 dst: tuple[str, int] = ("255.255.255.255", 2368), snaplen: int = 65535) -> None:
        self._own = not hasattr(target, "write")
        self._fh: BinaryIO = open(target, "wb") if self._own else target  # type: ignore[assignment]
        self.src_ip, self.src_port = ipaddress.IPv4Address(src[0]).packed, int(src[1])
        self.dst_ip, self.dst_port = ipaddress.IPv4Address(dst[0]).packed, int(dst[1])
        self.records = 0
        self._fh.write(struct.pack("<IHHiIII", 0xA1B2C3D4, 2, 4, 0, 0, snaplen, LINKTYPE_ETHERNET))

    def write(self, payload: bytes, stamp_s: float, src_port: int | None = None, dst_port: int | None = None) -> None:
        sport = self.src_port if src_port is None else src_port
        dport = self.dst_port if dst_port is None else dst_port
        udp = struct.pack("!HHHH", sport, dport, 8 + len(payload), 0) + payload
        ip = bytearray(struct.pack("!BBHHHBBH4s4s", 0x45, 0, 20 + len(udp), 0, 0x4000, 255, 17, 0,
                                   self.src_ip, self.dst_ip))
        ip[10:12] = struct.pack("!H", _ip_checksum(ip))
        frame = self._ETH + bytes(ip) + udp
        us_total = round(stamp_s * 1e6)
        sec, us = divmod(us_total, 1_000_000)
        self._fh.write(struct.pack("<IIII", sec, us, len(frame), len(frame)) + frame)
        self.records += 1

    def close(self) -> None:
        if self._own:
            self._fh.close()
        else:
            self._fh.flush()

    def __enter__(self) -> "PcapWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _ip_checksum(header: bytes) -> int:
    total = sum(struct.unpack(f"!{len(header) // 2}H", header))
    while total >> 16:
        total = (total & 0xFFFF) + (total >> 16)
    return ~total & 0xFFFF
