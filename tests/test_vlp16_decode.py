"""The VLP-16 decoder: point-for-point against velodyne_decoder on every real capture, and the packet rules on
packets built byte by byte."""
from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
import pytest

from drivers.vlp16 import packets as pk
from drivers.vlp16.decode import Vlp16Decoder
from drivers.vlp16.encode import encode_data_packet, encode_position_packet, steady_azimuths
from drivers.vlp16.packets import decode_position, nmea_checksum_ok
from drivers.vlp16.replay import load_capture
from tests.conftest import FIXTURES

CAPTURES = sorted((FIXTURES / "vlp16").glob("*.pcap"))
BACKENDS = ("numba", "numpy")


@lru_cache(maxsize=None)
def capture_packets(name: str):
    return [p for p in load_capture(FIXTURES / "vlp16" / name) if len(p.payload) == pk.DATA_PACKET_BYTES]


@lru_cache(maxsize=None)
def oracle(name: str) -> dict:
    """velodyne_decoder's points for a capture (stream decoder, default config), time as seconds past the hour."""
    import velodyne_decoder as vd          # a [dev] dependency: the peer decoder we are held to
    dec = vd.StreamDecoder(vd.Config(model=vd.Model.VLP16))
    scans = [r for p in capture_packets(name) if (r := dec.decode(p.stamp_s, p.payload)) is not None]
    if (r := dec.finish()) is not None:
        scans.append(r)
    pts = np.concatenate([np.asarray(p, dtype=np.float32).reshape(-1, 8) for _, p in scans])
    t = np.concatenate([np.mod(s.device + np.asarray(p)[:, 4].astype(np.float64), 3600.0) for s, p in scans])
    return dict(x=pts[:, 0], y=pts[:, 1], z=pts[:, 2], intensity=pts[:, 3], t=t, ring=pts[:, 6], kind=pts[:, 7])


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("capture", [c.name for c in CAPTURES])
def test_matches_velodyne_decoder(capture, backend):
    ref = oracle(capture)
    cloud = Vlp16Decoder(backend=backend).decode([p.payload for p in capture_packets(capture)]).cloud
    assert len(cloud) == len(ref["x"])
    a = np.lexsort((cloud.return_kind, cloud.ring, cloud.toh_s))
    b = np.lexsort((ref["kind"], ref["ring"], ref["t"]))
    assert np.array_equal(cloud.ring[a], ref["ring"][b].astype(np.uint8))
    assert np.array_equal(cloud.intensity[a], ref["intensity"][b].astype(np.uint8))
    assert np.array_equal(cloud.return_kind[a], ref["kind"][b].astype(np.uint8))
    ours = np.stack([cloud.x_m[a], cloud.y_m[a], cloud.z_m[a]]).astype(np.float64)
    theirs = np.stack([ref["x"][b], ref["y"][b], ref["z"][b]]).astype(np.float64)
    assert np.abs(np.linalg.norm(ours, axis=0) - np.linalg.norm(theirs, axis=0)).max() <= 1e-3
    az_o, az_r = np.degrees(np.arctan2(-ours[1], ours[0])), np.degrees(np.arctan2(-theirs[1], theirs[0]))
    near = np.hypot(theirs[0], theirs[1]) > 0.5            # azimuth of a point at the axis is ill-defined
    assert np.abs((az_o - az_r + 180) % 360 - 180)[near].max() <= 0.02
    assert np.abs(ours[2] - theirs[2]).max() <= 2e-3
    dt = np.abs(cloud.toh_s[a] - ref["t"][b])
    assert np.minimum(dt, 3600 - dt).max() <= 1e-6


@pytest.mark.parametrize("capture", [c.name for c in CAPTURES])
def test_backends_agree_exactly(capture):
    payloads = [p.payload for p in capture_packets(capture)]
    fast, slow = Vlp16Decoder(backend="numba"), Vlp16Decoder(backend="numpy")
    a, b = fast.decode(payloads), slow.decode(payloads)
    for name in ("x_m", "y_m", "z_m", "intensity", "ring", "laser", "toh_s", "return_kind"):
        assert np.array_equal(getattr(a.cloud, name), getattr(b.cloud, name)), name
    assert np.array_equal(a.azimuth_cdeg, b.azimuth_cdeg) and np.array_equal(a.packet_index, b.packet_index)
    assert {k: v for k, v in fast.stats.items() if v} == {k: v for k, v in slow.stats.items() if v}


# -- packets built byte by byte -------------------------------------------------------------------------------
def one_return(block: int, slot: int, raw: int, refl: int = 7) -> tuple[np.ndarray, np.ndarray]:
    dist, rf = np.zeros((12, 32), np.int64), np.zeros((12, 32), np.int64)
    dist[block, slot], rf[block, slot] = raw, refl
    return dist, rf


@pytest.mark.parametrize("backend", BACKENDS)
def test_geometry_of_one_return(backend):
    # laser 0 (-15 deg) in slot 16 (sequence B) of block 3, 10 m, block azimuth 90.00 deg
    az = steady_azimuths(9000 - 3 * 40)            # 600 rpm: 0.398 deg per block
    dist, refl = one_return(3, 16, 5000, refl=42)
    out = Vlp16Decoder(backend=backend).decode([encode_data_packet(az, dist, refl, toh_us=1_000_000)])
    c = out.cloud
    assert len(c) == 1 and c.laser[0] == 0 and c.ring[0] == 0 and c.intensity[0] == 42 and c.return_kind[0] == 1
    rate = ((az[11] - az[0]) % 36000) / (11 * 110.592e-6)             # azimuth units per second
    alpha = math.radians((az[3] + round(rate * 55.296e-6)) / 100.0)     # sequence B fires 55.296 us later
    w = math.radians(-15.0)
    assert c.x_m[0] == pytest.approx(10 * math.cos(w) * math.cos(alpha), abs=2e-4)
    assert c.y_m[0] == pytest.approx(-10 * math.cos(w) * math.sin(alpha), abs=2e-4)
    assert c.z_m[0] == pytest.approx(10 * math.sin(w) + 0.04191 * math.tan(-w), abs=1e-5)
    assert c.toh_s[0] == pytest.approx(1.0 + (55.296 * 7) * 1e-6, abs=1e-9)   # sequence 2*3+1
    assert out.offset_s[0] == pytest.approx(55.296 * 7e-6, abs=1e-9)


def test_ring_is_elevation_order():
    assert list(pk.RING_OF_LASER) == [0, 8, 1, 9, 2, 10, 3, 11, 4, 12, 5, 13, 6, 14, 7, 15]
    assert pk.VERTICAL_OFFSET_M[0] == pytest.approx(0.01123, abs=1e-5)
    assert pk.VERTICAL_OFFSET_M[15] == pytest.approx(-0.01123, abs=1e-5)


@pytest.mark.parametrize("backend", BACKENDS)
def test_min_range_and_last_mode(backend):
    dist = np.zeros((12, 32), np.int64)
    dist[0, :4] = [49, 50, 51, 0]                    # 0.098 m dropped; 0.100 m kept (>=, as velodyne_decoder)
    dec = Vlp16Decoder(backend=backend)
    out = dec.decode([encode_data_packet(steady_azimuths(0), dist, return_mode=pk.RETURN_LAST)])
    assert len(out) == 2 and set(out.cloud.return_kind) == {pk.KIND_LAST}
    assert dec.stats["returns_below_min_range"] == 1 and dec.stats["returns_zero"] == 384 - 3


@pytest.mark.parametrize("backend", BACKENDS)
def test_dual_return_rules(backend):
    az = steady_azimuths(1000, dual=True)
    dist, refl = np.zeros((12, 32), np.int64), np.zeros((12, 32), np.int64)
    dist[0, 0], dist[1, 0], refl[0, 0], refl[1, 0] = 1000, 1000, 10, 20   # equal: one "both", odd intensity
    dist[0, 1], dist[1, 1], refl[0, 1], refl[1, 1] = 3000, 1200, 5, 60    # differ: last + strongest
    dist[2, 5], dist[3, 5] = 0, 800                                       # only the strongest
    dist[4, 7], dist[5, 7] = 900, 0                                       # only the last
    dec = Vlp16Decoder(backend=backend)
    out = dec.decode([encode_data_packet(az, dist, refl, return_mode=pk.RETURN_DUAL)])
    c = out.cloud
    got = sorted(zip(c.toh_s.round(9), c.return_kind.tolist(), c.intensity.tolist(), c.laser.tolist()))
    r = np.hypot(np.hypot(c.x_m, c.y_m), c.z_m - pk.VERTICAL_OFFSET_M[c.laser])
    assert [k for _, k, _, _ in got] == [3, 1, 2, 1, 2]     # time order: pair 0 slots 0, 1; pair 1; pair 2
    assert got[0][2] == 20
    assert np.allclose(np.sort(r), [1.6, 1.8, 2.0, 2.4, 6.0], atol=1e-5)
    # pair k uses the single-return timing of block k: pair 2 slot 7 fires 2 * 110.592 + 7 * 2.304 us in
    assert c.toh_s.max() == pytest.approx((2 * 110.592 + 7 * 2.304) * 1e-6, abs=1e-9)
    assert dec.stats["returns_merged_dual"] == 1 and dec.stats["points_out"] == 5


@pytest.mark.parametrize("backend", BACKENDS)
def test_bad_packets_are_counted_not_raised(backend):
    good_dist = np.full((12, 32), 2000)
    az = steady_azimuths(500)
    good = encode_data_packet(az, good_dist)
    bad_flag = encode_data_packet(az, good_dist, flags=[0xEEFF] * 5 + [0xDDFF] + [0xEEFF] * 6)
    bad_az = encode_data_packet(np.r_[az[:11], 36001], good_dist)     # (36000 is 0.00 deg, not a bad azimuth)
    batch = [good, good[:-1], encode_data_packet(az, good_dist, return_mode=0x40),
             encode_data_packet(az, good_dist, product=0x99), encode_data_packet(az, good_dist, toh_us=pk.HOUR_US),
             bad_flag, bad_az, encode_data_packet(az, good_dist, flags=[0] * 12), b""]
    dec = Vlp16Decoder(backend=backend)
    out = dec.decode(batch)
    s = dec.stats
    assert (s["packet_wrong_length"], s["packet_bad_return_mode"], s["packet_unknown_product"],
            s["packet_bad_timestamp"], s["packet_no_valid_block"]) == (2, 1, 1, 1, 1)
    assert s["block_bad_flag"] == 1 + 12 and s["block_bad_azimuth"] == 1
    assert s["packets_decoded"] == 3 and len(out) == 384 + 2 * 352
    assert sorted(set(out.packet_index.tolist())) == [0, 5, 6]          # indices into the batch given
    assert list(out.packet_toh_us[[1, 2, 8]]) == [-1, -1, -1]
    assert dec.drops() == {"packet_wrong_length": 2, "packet_bad_return_mode": 1, "packet_unknown_product": 1,
                           "packet_bad_timestamp": 1, "packet_no_valid_block": 1, "block_bad_flag": 13,
                           "block_bad_azimuth": 1}


@pytest.mark.parametrize("backend", BACKENDS)
def test_dual_pair_with_one_bad_block_is_dropped_whole(backend):
    flags = [0xEEFF] * 12
    flags[3] = 0x1234
    dec = Vlp16Decoder(backend=backend)
    out = dec.decode([encode_data_packet(steady_azimuths(0, dual=True), np.full((12, 32), 700),
                                         return_mode=pk.RETURN_DUAL, flags=flags)])
    assert dec.stats["block_bad_flag"] == 1 and dec.stats["block_unpaired"] == 1
    assert len(out) == 5 * 32 and dec.stats["blocks_decoded"] == 10      # equal pairs: one point per slot


@pytest.mark.parametrize("backend", BACKENDS)
def test_product_mismatch_is_decoded_and_reported_once(backend):
    pkt = encode_data_packet(steady_azimuths(0), np.full((12, 32), 1000), product=0x21)   # old VLP-16 firmware
    dec = Vlp16Decoder(backend=backend)
    a = dec.decode([pkt, pkt], stamp_s=5.0)
    b = dec.decode([pkt], stamp_s=6.0)
    assert len(a) == 2 * 384 and len(b) == 384
    assert dec.stats["product_mismatch"] == 3
    events = dec.take_events()
    assert len(events) == 1 and events[0].kind == "product_mismatch" and "0x21" in events[0].detail
    assert events[0].stamp_s == 5.0 and dec.take_events() == []


@pytest.mark.parametrize("backend", BACKENDS)
def test_time_wraps_at_the_hour(backend):
    toh = pk.HOUR_US - 500                          # the packet's later firings fall after the top of the hour
    out = Vlp16Decoder(backend=backend).decode([encode_data_packet(steady_azimuths(0), np.full((12, 32), 900),
                                                                   toh_us=toh)])
    t = out.cloud.toh_s
    assert t.max() < 3600.0 and t[0] == pytest.approx(3599.9995, abs=1e-9)
    assert (t < 0.001).sum() == 384 - (np.asarray(pk.firing_offsets_us()) < 500).sum()


@pytest.mark.parametrize("backend", BACKENDS)
def test_one_usable_block_borrows_the_previous_rate(backend):
    dec = Vlp16Decoder(backend=backend)
    az = steady_azimuths(0)
    dec.decode([encode_data_packet(az, np.full((12, 32), 900))])
    flags = [0] * 11 + [0xEEFF]
    out = dec.decode([encode_data_packet(steady_azimuths(600), np.full((12, 32), 900), flags=flags)])
    rate = ((az[11] - az[0]) % 36000) / (11 * 110.592e-6)
    expect = (steady_azimuths(600)[11] + np.floor(rate * (55.296 + 15 * 2.304) * 1e-6 + 0.5)) % 36000
    assert len(out) == 32 and out.azimuth_cdeg[-1] == expect


def test_empty_batch_and_model_check():
    dec = Vlp16Decoder()
    assert len(dec.decode([])) == 0 and dec.stats["packets_in"] == 0
    with pytest.raises(ValueError, match="unknown lidar model"):
        Vlp16Decoder(model="hdl64")
    with pytest.raises(ValueError, match="min_range_m"):
        Vlp16Decoder(min_range_m=5, max_range_m=1)


# -- position packets ---------------------------------------------------------------------------------------
def test_position_packets_of_the_real_capture():
    pos = [decode_position(p.payload) for p in load_capture(CAPTURES[-1]) if p.port == pk.POSITION_PORT]
    assert len(pos) == 56 and all(p is not None for p in pos)
    assert {p.pps_name for p in pos} == {"locked"}
    assert pos[0].nmea.startswith("$GPRMC,214106,A,3707.8178,N") and nmea_checksum_ok(pos[0].nmea)
    data = capture_packets(CAPTURES[-1].name)
    toh = np.array([int.from_bytes(p.payload[1200:1204], "little") for p in data])
    assert toh.min() - 20_000 < pos[0].toh_us < toh.max()        # same clock as the data packets


def test_position_packet_round_trip_and_rejects():
    nmea = "$GPRMC,120000,A,0000.0000,N,00000.0000,E,0.0,0.0,010100,,,A*6A"
    p = decode_position(encode_position_packet(123_456, 1, nmea))
    assert (p.toh_us, p.pps_status, p.pps_name, p.nmea) == (123_456, 1, "synchronizing", nmea)
    assert decode_position(b"\x00" * 511) is None
    assert decode_position(encode_position_packet(pk.HOUR_US)) is None
    assert not nmea_checksum_ok(nmea[:-1] + "B") and not nmea_checksum_ok("garbage")


def test_a_mixed_batch_borrows_the_previous_packets_rate_in_firing_order():
    """Strongest at 600 rpm, dual at 1200 rpm, then a strongest packet with one usable block (it cannot measure
    its rate): it borrows the dual packet's, the packet before it, in both decoders (the numpy path used to borrow
    across its mode split, i.e. from the first packet). Found by the fuzz test."""
    from drivers.vlp16.encode import encode_data_packet, steady_azimuths
    dist = np.full((12, 32), 2500, np.uint16)
    first = encode_data_packet(steady_azimuths(1000.0, 600.0), dist, toh_us=1000)
    second = encode_data_packet(steady_azimuths(2000.0, 1200.0, dual=True), dist, toh_us=2000,
                                return_mode=pk.RETURN_DUAL)
    flags = np.full(12, 0x1234, np.uint16)
    flags[0] = pk.BLOCK_FLAG
    third = encode_data_packet(steady_azimuths(3000.0, 600.0), dist, toh_us=3000, flags=flags)
    batch = [first, second, third]
    fast, slow = Vlp16Decoder(backend="numba").decode(batch), Vlp16Decoder(backend="numpy").decode(batch)
    assert len(fast.cloud) == len(slow.cloud) > 0
    np.testing.assert_array_equal(fast.cloud.x_m, slow.cloud.x_m)
    np.testing.assert_array_equal(fast.azimuth_cdeg, slow.azimuth_cdeg)
    third_az = fast.azimuth_cdeg[fast.packet_index == 2].astype(np.int64)
    spread = (third_az - 3000) % 36000
    # 32 firings of one block at the dual packet's 1200 rpm span about twice what 600 rpm would turn
    assert spread.max() > 1.5 * ((steady_azimuths(3000.0, 600.0)[1] - 3000) % 36000)
