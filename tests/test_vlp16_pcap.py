"""Capture files: the classic and pcapng readers (several link types), the writer, and damaged files."""
from __future__ import annotations

import struct

import dpkt
import pytest

from drivers.vlp16.pcap import PcapError, PcapReader, PcapWriter
from drivers.vlp16.sources import PcapSource
from tests.conftest import FIXTURES

CAPTURE = FIXTURES / "vlp16" / "opendlv_vlp16_sampleshort_strongest.pcap"


def test_reads_the_real_capture():
    reader = PcapReader(CAPTURE)
    recs = list(reader)
    assert reader.format == "pcap" and not reader.truncated and reader.stats["records"] == 347
    sizes = sorted({len(r.payload) for r in recs})
    assert sizes == [512, 1206]
    assert sum(len(r.payload) == 1206 for r in recs) == 291
    first = recs[0]
    assert (first.src_ip, first.dst_ip) == ("192.168.1.200", "255.255.255.255")
    assert first.stamp_s == pytest.approx(1437687665.703, abs=1e-3)        # 2015-07-23T21:41:05.703Z
    # the same payloads as an independent reader (dpkt) finds
    with CAPTURE.open("rb") as fh:
        theirs = [bytes(dpkt.ethernet.Ethernet(buf).data.data.data) for _, buf in dpkt.pcap.Reader(fh)]
    assert [r.payload for r in recs] == theirs


def test_writer_round_trip_is_valid_for_dpkt(tmp_path):
    path = tmp_path / "out.pcap"
    payloads = [bytes([i]) * 1206 for i in range(5)] + [b"\x07" * 512]
    with PcapWriter(path) as w:
        for i, p in enumerate(payloads):
            port = 8308 if len(p) == 512 else None
            w.write(p, 1000.0 + i * 0.001327, src_port=port, dst_port=port)
    recs = list(PcapReader(path))
    assert [r.payload for r in recs] == payloads
    assert [r.dst_port for r in recs] == [2368] * 5 + [8308]
    assert recs[3].stamp_s == pytest.approx(1000.0 + 3 * 0.001327, abs=1e-6)
    assert (recs[0].src_ip, recs[0].dst_ip) == ("192.168.1.201", "255.255.255.255")
    with path.open("rb") as fh:
        for _, buf in dpkt.pcap.Reader(fh):
            ip = dpkt.ethernet.Ethernet(buf).data
            assert dpkt.in_cksum(bytes(ip)[:20]) == 0        # header checksum verifies
            assert ip.ttl == 255 and ip.data.ulen == 8 + len(ip.data.data)


def _ipv4_udp(payload: bytes, sport: int = 2368, dport: int = 2368, proto: int = 17, frag: int = 0x4000) -> bytes:
    udp = struct.pack("!HHHH", sport, dport, 8 + len(payload), 0) + payload
    return struct.pack("!BBHHHBBH4s4s", 0x45, 0, 20 + len(udp), 0, frag, 64, proto, 0,
                       bytes([192, 168, 1, 201]), bytes([255, 255, 255, 255])) + udp


def _pcapng(frames: list[tuple[int, bytes]], link: int, tsresol: int | None = 9) -> bytes:
    """A little pcapng: SHB, one IDB (optionally with if_tsresol), one EPB per (timestamp units, frame)."""
    def block(btype: int, body: bytes) -> bytes:
        body += b"\x00" * (-len(body) % 4)
        n = 12 + len(body)
        return struct.pack("<II", btype, n) + body + struct.pack("<I", n)
    shb = block(0x0A0D0D0A, struct.pack("<IHHq", 0x1A2B3C4D, 1, 0, -1))
    opts = (struct.pack("<HHB3x", 9, 1, tsresol) if tsresol is not None else b"") + struct.pack("<HH", 0, 0)
    idb = block(1, struct.pack("<HHI", link, 0, 65535) + opts)
    epbs = b"".join(block(6, struct.pack("<IIIII", 0, ts >> 32, ts & 0xFFFFFFFF, len(f), len(f)) + f)
                    for ts, f in frames)
    return shb + idb + epbs


def test_pcapng_with_linux_sll_and_nanoseconds(tmp_path):
    sll = lambda p: struct.pack("!HHH8sH", 0, 1, 6, b"\x00" * 8, 0x0800) + _ipv4_udp(p)   # noqa: E731
    frames = [(1_500_000_000_123_456_789, sll(b"a" * 1206)), (1_500_000_000_124_000_000, sll(b"b" * 512))]
    path = tmp_path / "sll.pcapng"
    path.write_bytes(_pcapng(frames, link=113))
    reader = PcapReader(path)
    recs = list(reader)
    assert reader.format == "pcapng" and [r.payload for r in recs] == [b"a" * 1206, b"b" * 512]
    assert recs[0].stamp_s == pytest.approx(1_500_000_000.123456789, abs=1e-6)


def test_ethernet_vlan_and_other_traffic_skipped(tmp_path):
    eth = b"\xff" * 6 + b"\x60\x76\x88\x00\x00\x00"
    vlan = eth + struct.pack("!HHH", 0x8100, 5, 0x0800) + _ipv4_udp(b"v" * 1206)
    arp = eth + struct.pack("!H", 0x0806) + b"\x00" * 28
    tcp = eth + struct.pack("!H", 0x0800) + _ipv4_udp(b"t" * 10, proto=6)
    frag = eth + struct.pack("!H", 0x0800) + _ipv4_udp(b"f" * 10, frag=0x2000)
    path = tmp_path / "mixed.pcapng"
    path.write_bytes(_pcapng([(i, f) for i, f in enumerate([vlan, arp, tcp, frag])], link=1, tsresol=None))
    reader = PcapReader(path)
    assert [r.payload for r in reader] == [b"v" * 1206]
    assert (reader.stats["skipped_not_ipv4"], reader.stats["skipped_not_udp"], reader.stats["skipped_fragment"]) \
        == (1, 1, 1)


def test_big_endian_classic_and_raw_ip(tmp_path):
    frame = _ipv4_udp(b"r" * 1206)
    data = struct.pack(">IHHiIII", 0xA1B2C3D4, 2, 4, 0, 0, 65535, 101)
    data += struct.pack(">IIII", 10, 500_000, len(frame), len(frame)) + frame
    path = tmp_path / "be.pcap"
    path.write_bytes(data)
    (rec,) = list(PcapReader(path))
    assert rec.payload == b"r" * 1206 and rec.stamp_s == 10.5


def test_truncated_and_corrupt_files(tmp_path):
    raw = CAPTURE.read_bytes()
    cut = tmp_path / "cut.pcap"
    cut.write_bytes(raw[:24 + 16 + 1248 + 16 + 100])       # one whole record, then half of the next
    reader = PcapReader(cut)
    assert len(list(reader)) == 1 and reader.truncated and not reader.corrupt
    bad = bytearray(raw[:24 + 2 * (16 + 1248)])
    bad[24 + 16 + 1248 + 8:24 + 16 + 1248 + 12] = struct.pack("<I", 10_000_000)   # absurd caplen
    corrupt = tmp_path / "corrupt.pcap"
    corrupt.write_bytes(bytes(bad))
    reader = PcapReader(corrupt)
    assert len(list(reader)) == 1 and reader.corrupt


def test_not_a_capture(tmp_path):
    junk = tmp_path / "junk.pcap"
    junk.write_bytes(b"this is not a capture at all")
    with pytest.raises(PcapError, match="not a pcap or pcapng capture"):
        PcapReader(junk)
    with pytest.raises(FileNotFoundError):
        PcapReader(tmp_path / "absent.pcap")


def test_pcap_source_keeps_only_sensor_ports(tmp_path):
    path = tmp_path / "ports.pcap"
    with PcapWriter(path) as w:
        w.write(b"d" * 1206, 1.0)
        w.write(b"x" * 100, 1.1, src_port=5353, dst_port=5353)
        w.write(b"p" * 512, 1.2, src_port=8308, dst_port=8308)
    src = PcapSource(path)
    got = src.read(10)
    assert [(p.port, len(p.payload)) for p in got] == [(2368, 1206), (8308, 512)]
    assert src.stats["skipped_other_port"] == 1 and src.read(10) == []
