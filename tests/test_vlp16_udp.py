"""The live path for real: a capture replayed to a loopback UDP port, received by UdpSource, decoded; plus the
in-process queue source and the replayer's pacing on an injected clock."""
from __future__ import annotations

import socket
import threading
import time

import numpy as np
import pytest

from drivers.vlp16 import packets as pk
from drivers.vlp16.config import Vlp16Config
from drivers.vlp16.decode import Vlp16Decoder
from drivers.vlp16.pipeline import Vlp16FrontEnd
from drivers.vlp16.replay import Replayer, load_capture
from drivers.vlp16.sources import QueueSource, UdpSource
from runtime.clock import SimClock
from tests.conftest import FIXTURES

CAPTURE = FIXTURES / "vlp16" / "opendlv_vlp16_sampleshort_strongest.pcap"


def receive(source, expected: int, deadline_s: float = 10.0):
    got, end = [], time.monotonic() + deadline_s
    while len(got) < expected and time.monotonic() < end:
        got += source.read(1000, 0.1)
    return got


def test_loopback_replay_decodes_to_the_same_points():
    packets = load_capture(CAPTURE)
    with UdpSource("127.0.0.1", data_port=0, position_port=0, rcvbuf_bytes=4 << 20) as src:
        ports = {pk.DATA_PORT: src.data_port, pk.POSITION_PORT: src.position_port}
        replayer = Replayer(packets, "127.0.0.1", ports, speed=10.0)
        result = {}
        sender = threading.Thread(target=lambda: result.setdefault("stats", replayer.run()))
        t_start = time.monotonic()
        sender.start()
        got = receive(src, len(packets))
        sender.join(10)
        t_end = time.monotonic()
        drops = src.stats["kernel_drops"]
        assert src.kernel_timestamps
    assert result["stats"].sent == len(packets) and drops == 0
    assert len(got) == len(packets)
    data = [p for p in got if p.port == ports[pk.DATA_PORT]]
    assert len(data) == 291 and len(got) - len(data) == 56
    # the replayer paces: it cannot have finished faster than the capture's span / speed
    assert result["stats"].duration_s >= 0.9 * (packets[-1].stamp_s - packets[0].stamp_s) / 10.0
    stamps = np.array([p.stamp_s for p in got])
    assert t_start <= stamps.min() and stamps.max() <= t_end          # kernel stamps on the monotonic clock
    from_file = Vlp16Decoder().decode([p.payload for p in packets if p.port == pk.DATA_PORT]).cloud
    live = Vlp16Decoder().decode([p.payload for p in data]).cloud
    for name in ("x_m", "y_m", "z_m", "intensity", "ring", "laser", "toh_s", "return_kind"):
        assert np.array_equal(getattr(live, name), getattr(from_file, name)), name
    # and the whole front end, fed with live receive stamps, assembles the same revolutions as from the file
    cfg_ports = dict(data_port=ports[pk.DATA_PORT], position_port=ports[pk.POSITION_PORT])
    front = Vlp16FrontEnd(Vlp16Config(**cfg_ports))
    revs = front.step(got) + front.finish()
    ref = Vlp16FrontEnd()
    ref_revs = ref.step(packets) + ref.finish()
    assert [len(r.points) for r in revs] == [len(r.points) for r in ref_revs]
    assert front.position.nmea == ref.position.nmea


def test_udp_source_reads_in_batches_and_times_out():
    with UdpSource("127.0.0.1", data_port=0, position_port=None) as src:
        assert src.position_port is None and src.rcvbuf_bytes >= 256 << 10
        t0 = time.monotonic()
        assert src.read(10, 0.05) == []
        assert time.monotonic() - t0 >= 0.04
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
            for i in range(5):
                tx.sendto(bytes([i]) * 1206, ("127.0.0.1", src.data_port))
        first = src.read(3, 1.0)
        rest = receive(src, 2, 2.0)
    assert [p.payload[0] for p in first + rest] == [0, 1, 2, 3, 4] and len(first) == 3
    assert all(p.port == src.data_port for p in first)


def test_queue_source_has_the_same_interface():
    q = QueueSource(max_packets=3)
    assert q.read(5, 0.0) == []
    threading.Timer(0.05, lambda: q.push(b"late", 2.0)).start()
    (p,) = q.read(5, 2.0)                                   # waits for the push from another thread
    assert (p.payload, p.stamp_s, p.port) == (b"late", 2.0, pk.DATA_PORT)
    for i in range(5):
        q.push(bytes([i]), float(i), port=pk.POSITION_PORT)
    got = q.read(10, 0.0)
    assert [x.payload[0] for x in got] == [2, 3, 4] and q.stats["dropped_full"] == 2
    q.close()
    assert q.read(1, 1.0) == []


def test_replayer_paces_on_the_injected_clock():
    packets = load_capture(CAPTURE)[:60]
    clock = SimClock(100.0)
    with UdpSource("127.0.0.1", data_port=0, position_port=0) as src:
        ports = {pk.DATA_PORT: src.data_port, pk.POSITION_PORT: src.position_port}
        stats = Replayer(packets, "127.0.0.1", ports, speed=2.0, clock=clock).run()
        got = receive(src, len(packets), 5.0)
    span = packets[-1].stamp_s - packets[0].stamp_s
    assert stats.sent == 60 and stats.late == 0 and len(got) == 60
    assert clock.now() - 100.0 == pytest.approx(span / 2.0, abs=1e-9)
    with pytest.raises(ValueError):
        Replayer(packets, speed=-1)


def test_kernel_drop_counter_reports_an_overflowing_socket():
    burst, after = 300, 5
    with UdpSource("127.0.0.1", data_port=0, position_port=None, rcvbuf_bytes=4096) as src:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
            for i in range(burst):                             # bounded burst; nobody reads meanwhile
                tx.sendto(bytes([i % 256]) * 1206, ("127.0.0.1", src.data_port))
            got = receive(src, burst, 0.3)
            # the kernel stamps its drop count on datagrams queued after the drops: a live stream keeps coming
            for i in range(after):                             # one at a time: these all fit
                tx.sendto(b"\xff" * 1206, ("127.0.0.1", src.data_port))
                got += receive(src, 1, 2.0)
        drops = src.stats["kernel_drops"]
    assert src.rcvbuf_bytes < 64 << 10 and len(got) < burst
    assert drops > 0 and len(got) + drops == burst + after     # SO_RXQ_OVFL accounts for every lost datagram
