"""Fuzz: random, mutated and structurally odd packets and truncated/mutated captures never raise, the drop counters
add up, and the numba and numpy decoders agree bit for bit. Fixed example budget, derandomised, for CI."""
from __future__ import annotations

import struct
import tempfile
from functools import lru_cache
from pathlib import Path

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from drivers.vlp16 import packets as pk
from drivers.vlp16.capture import run_capture
from drivers.vlp16.decode import Vlp16Decoder
from drivers.vlp16.encode import encode_data_packet
from drivers.vlp16.pcap import PcapError, PcapReader
from drivers.vlp16.replay import load_capture
from tests.conftest import FIXTURES

FUZZ = settings(max_examples=60, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
CAPTURE = FIXTURES / "vlp16" / "opendlv_vlp16_sampleshort_strongest.pcap"
DUAL = FIXTURES / "vlp16" / "floriantimm_vlp16_dual.pcap"


@lru_cache(maxsize=None)
def real_packets(path: Path) -> tuple[bytes, ...]:
    return tuple(p.payload for p in load_capture(path) if len(p.payload) == pk.DATA_PACKET_BYTES)[:40]


# header bytes are where the decoder's decisions are: flags, azimuths, timestamp, mode, product
HOT_OFFSETS = sorted({b * 100 + k for b in range(12) for k in range(4)} | set(range(1200, 1206)))


@st.composite
def mutated_packet(draw) -> bytes:
    source = real_packets(draw(st.sampled_from([CAPTURE, DUAL])))
    data = bytearray(source[draw(st.integers(0, len(source) - 1))])
    for _ in range(draw(st.integers(0, 6))):
        where = draw(st.one_of(st.sampled_from(HOT_OFFSETS), st.integers(0, len(data) - 1)))
        data[where] = draw(st.integers(0, 255))
    cut = draw(st.sampled_from([None, None, None, 0, 1, 100, 1205, 1207]))
    if cut is not None:
        data = data[:cut] if cut < len(data) else data + b"\x00"
    return bytes(data)


@st.composite
def structured_packet(draw) -> bytes:
    """Well-formed layout with adversarial values: any azimuths, distances, flags, modes and products."""
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    az = rng.integers(0, 65536, 12) if draw(st.booleans()) else (np.arange(12) * 40 + rng.integers(0, 36000)) % 36000
    dist = rng.integers(0, 65536, (12, 32)) * (rng.random((12, 32)) < 0.7)
    if draw(st.booleans()):                                   # dual-style equal pairs
        dist[1::2] = np.where(rng.random((6, 32)) < 0.8, dist[0::2], dist[1::2])
    flags = np.where(rng.random(12) < draw(st.sampled_from([0.0, 0.1, 0.9])), rng.integers(0, 65536, 12), 0xEEFF)
    mode = draw(st.sampled_from([0x37, 0x38, 0x39, 0x39, 0x00, 0x3A]))
    product = draw(st.sampled_from([0x22, 0x22, 0x21, 0x24, 0x00]))
    toh = draw(st.sampled_from([0, 1, pk.HOUR_US - 1, pk.HOUR_US, 2**32 - 1, int(rng.integers(0, pk.HOUR_US))]))
    return encode_data_packet(az, dist, rng.integers(0, 256, (12, 32)), toh, mode, product, flags)


packet_lists = st.lists(st.one_of(mutated_packet(), structured_packet(), st.binary(max_size=1300)),
                        min_size=0, max_size=6)


def assert_counters_add_up(dec: Vlp16Decoder, n_packets: int) -> None:
    s = dec.stats
    assert s["packets_in"] == n_packets
    packet_drops = sum(s[k] for k in ("packet_wrong_length", "packet_bad_return_mode", "packet_unknown_product",
                                      "packet_bad_timestamp", "packet_no_valid_block"))
    assert s["packets_decoded"] + packet_drops == n_packets
    block_drops = s["block_bad_flag"] + s["block_bad_azimuth"] + s["block_unpaired"]
    assert 12 * (s["packets_decoded"] + s["packet_no_valid_block"]) == s["blocks_decoded"] + block_drops
    returns = sum(s[k] for k in ("returns_zero", "returns_below_min_range", "returns_above_max_range",
                                 "returns_merged_dual"))
    assert 32 * s["blocks_decoded"] == s["points_out"] + returns


@FUZZ
@given(batches=st.lists(packet_lists, min_size=1, max_size=3))
def test_random_and_mutated_packets_never_raise(batches):
    fast, slow = Vlp16Decoder(backend="numba"), Vlp16Decoder(backend="numpy")
    for batch in batches:
        a, b = fast.decode(batch), slow.decode(batch)
        c = a.cloud
        assert len(c) == len(b.cloud)
        for name in ("x_m", "y_m", "z_m", "intensity", "ring", "laser", "toh_s", "return_kind"):
            assert np.array_equal(getattr(c, name), getattr(b.cloud, name)), name
        assert np.array_equal(a.azimuth_cdeg, b.azimuth_cdeg)
        assert np.array_equal(a.packet_index, b.packet_index)
        assert np.array_equal(a.packet_toh_us, b.packet_toh_us)
        assert np.isfinite(c.x_m).all() and np.isfinite(c.y_m).all() and np.isfinite(c.z_m).all()
        assert (c.ring < 16).all() and (c.laser < 16).all() and set(c.return_kind.tolist()) <= {1, 2, 3}
        assert (a.azimuth_cdeg < 36000).all() and ((c.toh_s >= 0) & (c.toh_s < 3600)).all()
        assert ((a.packet_index >= 0) & (a.packet_index < len(batch))).all()
    assert_counters_add_up(fast, sum(len(b) for b in batches))
    assert {k: v for k, v in fast.stats.items() if v} == {k: v for k, v in slow.stats.items() if v}


@lru_cache(maxsize=None)
def capture_bytes() -> bytes:
    return CAPTURE.read_bytes()[:24 + 60 * 1264]          # the global header and the first 60-odd records


@lru_cache(maxsize=None)
def record_ends() -> tuple[int, ...]:
    """Byte offset where each whole record of ``capture_bytes()`` ends (walked independently of the reader)."""
    data, at, ends = capture_bytes(), 24, []
    while at + 16 <= len(data):
        at += 16 + int.from_bytes(data[at + 8:at + 12], "little")
        if at <= len(data):
            ends.append(at)
    return tuple(ends)


@lru_cache(maxsize=None)
def pcapng_bytes() -> bytes:
    """The same records re-framed as pcapng (one interface, nanosecond stamps)."""
    from tests.test_vlp16_pcap import _pcapng
    data, at, frames = capture_bytes(), 24, []
    for end in record_ends():
        sec, frac = struct.unpack("<II", data[at:at + 8])
        frames.append(((sec * 1_000_000 + frac) * 1000, data[at + 16:end]))
        at = end
    return _pcapng(frames, link=1)


@FUZZ
@given(cut=st.integers(0, 60 * 1300), flips=st.lists(st.tuples(st.integers(0, 60 * 1300), st.integers(0, 255)),
                                                     max_size=4))
def test_mutated_pcapng_never_raises(cut, flips):
    data = bytearray(pcapng_bytes())
    for where, value in flips:
        data[where % len(data)] = value
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "cut.pcapng"
        path.write_bytes(bytes(data[:cut]))
        try:
            reader = PcapReader(path)
        except PcapError:
            assert cut < 4 or data[:4] != b"\x0a\x0d\x0d\x0a"
            return
        records = list(reader)
        if not flips:
            assert [len(r.payload) for r in records] == [len(r.payload) for r in PcapReader(CAPTURE)][:len(records)]
        run = run_capture(path)
        assert_counters_add_up(run.front.decoder, run.data_packets)


@FUZZ
@given(cut=st.integers(0, 24 + 60 * 1264), flips=st.lists(st.tuples(st.integers(0, 24 + 60 * 1264 - 1),
                                                                     st.integers(0, 255)), max_size=4))
def test_truncated_and_mutated_captures_never_raise(cut, flips):
    data = bytearray(capture_bytes())
    for where, value in flips:
        data[where] = value
    data = bytes(data[:cut])
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "cut.pcap"
        path.write_bytes(data)
        try:
            reader = PcapReader(path)
        except PcapError:
            assert data[:4] not in (b"\xd4\xc3\xb2\xa1", b"\xa1\xb2\xc3\xd4", b"\x4d\x3c\xb2\xa1",
                                    b"\xa1\xb2\x3c\x4d", b"\x0a\x0d\x0d\x0a")
            return
        records = list(reader)
        assert len(records) <= len(record_ends())
        if not flips:
            whole = sum(end <= cut for end in record_ends())
            assert reader.stats["records"] == whole
            assert reader.truncated == (cut not in (24,) + record_ends()[:whole] or 0 < cut < 24)
        run = run_capture(path)
        assert run.points == sum(len(r.points) for r in run.revolutions)
        assert_counters_add_up(run.front.decoder, run.data_packets)
