"""RunRecorder and RecordingCanBus (``hexplore run --record``): files that read back, rotation at the size, the disk
cap, a full disk as an event that never reaches the caller, the caller's cost, and a recording that replays like
the one it was copied from."""
from __future__ import annotations

import errno
import json
import time
import uuid

import can
import pytest

from drivers.scout.canlog import LogProblem, read_log
from drivers.vlp16.pcap import PcapReader
from runtime.clock import SimClock
from runtime.config import to_dict
from runtime.messages import Event, Severity
from runtime.recording import (PCAP_HEADER_BYTES, PCAP_RECORD_OVERHEAD_BYTES, RecordError, RecordingCanBus,
                               RunRecorder, sha256_of)
from runtime.settings import Settings, settings_from_dict
from tests.conftest import FIXTURES

PAYLOAD = bytes(range(256)) * 4 + bytes(182)          # 1206 bytes, a data packet's size
RECORD = PCAP_RECORD_OVERHEAD_BYTES + len(PAYLOAD)


def _recorder(tmp_path, **kw) -> RunRecorder:
    kw.setdefault("clock", SimClock(0.0))
    return RunRecorder(tmp_path / "rec", **kw)


def test_files_read_back_with_the_drivers_readers(tmp_path):
    clock = SimClock(10.0)
    model = FIXTURES / "closed_loop_small" / "meta.json"          # any file: the hash is what is checked
    settings = Settings()
    rec = _recorder(tmp_path, clock=clock, settings=settings, explorer="frontier", seed=7, model_path=model,
                    epoch_s=1_700_000_000.0)
    stamps = [10.0 + 0.001327 * i for i in range(50)]
    for i, t in enumerate(stamps):
        rec.lidar(PAYLOAD[:-1] + bytes([i]), t)
    rec.lidar(b"\x00" * 512, 10.05)                                  # a position packet goes to its port
    rec.can(can.Message(arbitration_id=0x221, data=bytes(8)), True, stamp_s=10.02)
    rec.can(can.Message(arbitration_id=0x111, data=bytes([0, 100, 0, 0, 0, 0, 0, 0])), False, stamp_s=10.03)
    rec.event(Event(10.04, "scout", "can_mode", "CAN mode confirmed", Severity.INFO))
    rec.close()
    d = tmp_path / "rec"
    pcap = list(PcapReader(d / "lidar-0000.pcap"))
    assert [r.payload[-1] for r in pcap[:50]] == list(range(50))
    assert [r.stamp_s - 1_700_000_000.0 for r in pcap[:50]] == pytest.approx(stamps, abs=1e-6)
    assert pcap[50].dst_port == 8308 and len(pcap[50].payload) == 512
    frames = list(read_log(d / "can-0000.log"))
    assert not any(isinstance(f, LogProblem) for f in frames)
    assert [(f.arbitration_id, f.is_rx) for f in frames] == [(0x221, True), (0x111, False)]
    assert [f.timestamp - 1_700_000_000.0 for f in frames] == pytest.approx([10.02, 10.03], abs=1e-6)
    assert frames[1].data == bytearray([0, 100, 0, 0, 0, 0, 0, 0])
    events = [json.loads(line) for line in (d / "events.jsonl").read_text().splitlines()]
    assert events == [{"t": 10.04, "source": "scout", "kind": "can_mode", "detail": "CAN mode confirmed",
                       "severity": "info"}]
    assert settings_from_dict(json.loads((d / "config.json").read_text())) == settings
    meta = json.loads((d / "meta.json").read_text())
    assert meta["explorer"] == "frontier" and meta["seed"] == 7 and meta["model_sha256"] == sha256_of(model)
    assert meta["epoch_s"] == 1_700_000_000.0 and meta["start_s"] == 10.0
    assert meta["lidar_packets"] == 51 and meta["can_frames"] == 2 and meta["events"] == 1


def test_rotation_happens_at_the_size(tmp_path):
    rotate = 64 * 1024
    rec = _recorder(tmp_path, rotate_bytes=rotate, max_total_bytes=64 << 20)
    n = 300
    for i in range(n):
        rec.lidar(PAYLOAD, 0.001 * i)
    rec.close()
    files = sorted((tmp_path / "rec").glob("lidar-*.pcap"))
    total = PCAP_HEADER_BYTES * len(files) + n * RECORD
    assert len(files) >= n * RECORD // (rotate + RECORD)
    for f in files[:-1]:
        assert rotate <= f.stat().st_size < rotate + RECORD          # closed at the first record past the size
    assert files[-1].stat().st_size < rotate + RECORD
    assert sum(f.stat().st_size for f in files) == total
    assert [f.name for f in files] == [f"lidar-{i:04d}.pcap" for i in range(len(files))]
    assert sum(len(list(PcapReader(f))) for f in files) == n


def test_the_disk_cap_holds_and_the_oldest_lidar_goes_first(tmp_path):
    rotate = 64 * 1024
    cap = 2 * rotate + (1 << 20)
    rec = _recorder(tmp_path, rotate_bytes=rotate, max_total_bytes=cap)
    for i in range(3000):                                    # ~3.8 MB of packets, three times the cap
        rec.lidar(PAYLOAD, 0.001 * i)
        if i % 500 == 0:
            rec.can(can.Message(arbitration_id=0x221, data=bytes(8)), True, stamp_s=0.001 * i)
    rec.close()
    d = tmp_path / "rec"
    on_disk = sum(f.stat().st_size for f in d.iterdir())
    meta_bytes = (d / "meta.json").stat().st_size
    assert on_disk - meta_bytes <= cap
    lidar = sorted(d.glob("lidar-*.pcap"))
    indices = [int(f.stem.split("-")[1]) for f in lidar]
    assert indices == list(range(indices[0], indices[0] + len(indices))) and indices[0] > 0   # the newest kept
    assert (d / "can-0000.log").exists()                   # CAN (small) outlives the older lidar files
    kinds = [e.kind for e in rec.take_events()]
    assert kinds.count("record_deleted") == rec.stats.files_deleted == indices[0]


class _FullDisk:
    """A file whose writes fail with ``err`` once ``room`` bytes are written (a disk filling up)."""

    def __init__(self, path, mode, room: int, err: int) -> None:
        self.fh, self.room, self.err = open(path, mode), room, err

    def write(self, data):
        if self.room < len(data):
            raise OSError(self.err, "No space left on device" if self.err == errno.ENOSPC else "I/O error")
        self.room -= len(data)
        return self.fh.write(data)

    def flush(self):
        self.fh.flush()

    def close(self):
        self.fh.close()


@pytest.mark.parametrize("err,kind", [(errno.ENOSPC, "record_disk_full"), (errno.EIO, "record_error")])
def test_a_full_disk_is_an_event_and_the_caller_keeps_running(tmp_path, err, kind):
    def opener(path, mode):
        return _FullDisk(path, mode, 20_000, err) if str(path).endswith(".pcap") else open(path, mode)

    rec = _recorder(tmp_path, opener=opener)
    t0 = time.perf_counter()
    for i in range(2000):
        rec.lidar(PAYLOAD, 0.001 * i)                       # never raises
    deadline = time.monotonic() + 10.0
    while rec.recording and time.monotonic() < deadline:
        time.sleep(0.01)
    for i in range(2000):                                   # after the failure: still fine, refused cheaply
        rec.lidar(PAYLOAD, 2.0 + 0.001 * i)
    assert time.perf_counter() - t0 < 10.0
    assert not rec.recording
    events = rec.take_events()
    assert [e.kind for e in events] == [kind] and events[0].severity == Severity.ERROR
    assert rec.stats.refused_after_stop >= 2000
    rec.close()                                             # never raises either
    assert len(list(PcapReader(tmp_path / "rec" / "lidar-0000.pcap"))) == rec.stats.lidar_packets < 2000


def test_a_writer_behind_drops_and_counts_instead_of_blocking(tmp_path):
    import threading
    gate = threading.Event()

    class Slow:
        def __init__(self, path, mode):
            self.fh = open(path, mode)

        def write(self, data):
            gate.wait(5.0)
            return self.fh.write(data)

        def flush(self):
            self.fh.flush()

        def close(self):
            self.fh.close()

    rec = _recorder(tmp_path, queue_items=100,
                    opener=lambda p, m: Slow(p, m) if str(p).endswith(".pcap") else open(p, m))
    t0 = time.perf_counter()
    for i in range(1000):
        rec.lidar(PAYLOAD, 0.001 * i)
    elapsed = time.perf_counter() - t0
    gate.set()
    rec.close()
    assert elapsed < 1.0                                    # the caller never waited for the disk
    assert rec.stats.dropped["lidar"] >= 500                # what did not fit in the queue was dropped, counted
    assert rec.stats.dropped["lidar"] + rec.stats.lidar_packets == 1000
    assert "record_dropped" in [e.kind for e in rec.take_events()]


def test_the_callers_cost_per_packet_is_microseconds(tmp_path):
    rec = _recorder(tmp_path)
    n = 20_000
    t0 = time.perf_counter()
    for i in range(n):
        rec.lidar(PAYLOAD, 0.000663 * i)
    per_packet_us = (time.perf_counter() - t0) / n * 1e6
    rec.close()
    assert rec.stats.lidar_packets + sum(rec.stats.dropped.values()) == n
    # a dual-return VLP-16 sends 1508 packets/s: even 50 us each would be 7.5 % of one core; measured ~1 us
    assert per_packet_us < 50.0, per_packet_us


def test_recording_bus_logs_both_directions_on_the_injected_clock(tmp_path):
    clock = SimClock(5.0)
    rec = _recorder(tmp_path, clock=clock, epoch_s=100.0)
    channel = f"hexplore-rec-{uuid.uuid4().hex}"
    base = can.Bus(interface="virtual", channel=channel)
    host = RecordingCanBus(can.Bus(interface="virtual", channel=channel), rec)
    try:
        base.send(can.Message(arbitration_id=0x211, data=bytes([0, 1, 0, 0, 0, 0, 0, 1])))
        clock.set(5.25)
        assert host.recv(timeout=1.0).arbitration_id == 0x211
        clock.set(5.5)
        host.send(can.Message(arbitration_id=0x421, data=bytes([1, 0, 0, 0, 0, 0, 0, 0])))
        assert base.recv(timeout=1.0).arbitration_id == 0x421
        assert host.recv(timeout=0) is None
    finally:
        host.shutdown()
        base.shutdown()
    rec.close()
    frames = list(read_log(tmp_path / "rec" / "can-0000.log"))
    assert [(f.arbitration_id, f.is_rx, round(f.timestamp, 6)) for f in frames] == [(0x211, True, 105.25),
                                                                                    (0x421, False, 105.5)]


def test_refuses_a_folder_that_holds_a_recording_and_nonsense_sizes(tmp_path):
    _recorder(tmp_path).close()
    with pytest.raises(RecordError, match="already holds a recording"):
        _recorder(tmp_path)
    with pytest.raises(RecordError, match="max_total_bytes"):
        RunRecorder(tmp_path / "other", clock=SimClock(), rotate_bytes=1 << 20, max_total_bytes=1 << 20)


def test_a_run_recording_replays_like_the_recording_it_was_copied_from(tmp_path):
    """Copy the committed sim recording through RunRecorder (small rotated files), then replay both: the same
    runtime outputs, bit for bit (only the input file names in summary.json differ)."""
    from runtime.replay import OUTPUTS, pin_model, plan_recording, run_replay
    src = FIXTURES / "closed_loop_small"
    meta = json.loads((src / "meta.json").read_text())
    epoch = meta["epoch_s"]
    clock = SimClock(0.0)
    settings = settings_from_dict(meta["config"]["runtime"])
    rec = RunRecorder(tmp_path / "run", clock=clock, settings=settings, explorer=meta["explorer"],
                      seed=meta["seed"], epoch_s=epoch, rotate_bytes=1 << 20, max_total_bytes=64 << 20)
    items = [(r.stamp_s - epoch, "L", r) for r in PcapReader(src / "lidar.pcap")]
    items += [(m.timestamp - epoch, "C", m) for m in read_log(src / "can.log") if isinstance(m, can.Message)]
    for t, kind, x in sorted(items, key=lambda i: (i[0], i[1])):
        if kind == "L":
            rec.lidar(x.payload, t)
        else:
            rec.can(x, x.is_rx, stamp_s=t)
    rec.close()
    assert not rec.stats.dropped and len(list((tmp_path / "run").glob("lidar-*.pcap"))) >= 5
    a = run_replay(pin_model(plan_recording(src), None, False), tmp_path / "a")
    b = run_replay(pin_model(plan_recording(tmp_path / "run"), None, False), tmp_path / "b")
    for name in OUTPUTS:
        if name != "summary.json":
            assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes(), name
    for s in (a, b):
        s["inputs"]["lidar"].pop("files"), s["inputs"]["can"].pop("files")
    assert a == b
    assert a["inputs"]["lidar"]["data_packets"] == meta["lidar_packets"]
    assert to_dict(settings) == json.loads((tmp_path / "run" / "config.json").read_text())
