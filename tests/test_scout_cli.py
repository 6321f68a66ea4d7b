"""`hexplore can decode|odometry|calibrate|record|replay` and `hexplore bench can`, run as real subprocesses on logs
written here byte by byte (struct, not our codec)."""
from __future__ import annotations

import json
import math
import random
import struct
import subprocess
import sys
import time

import can
import pytest

from drivers.scout.bus import open_bus
from drivers.scout.config import BusConfig
from runtime.cli import main
from tests.conftest import REPO, assert_clean_error, run_cli

T0 = 1765600000.0


def line(t, fid, data, direction="R"):
    return f"({T0 + t:.6f}) can0 {fid:03X}#{data.hex().upper()} {direction}"


def known_log(path, extra=()):
    """2 s straight at 0.5 m/s: 101 x (0x221, 0x311), 0x211 at 10 Hz, 0x111 sent at 0.3 m/s / -0.1 rad/s."""
    rows, left = [], 123456
    for k in range(101):
        t = k * 0.02
        rows.append(line(t, 0x221, struct.pack(">hh4x", 500, 0)))
        rows.append(line(t + 0.001, 0x311, struct.pack(">ii", left + 10 * k, left + 10 * k)))
        if k % 5 == 0:
            rows.append(line(t + 0.002, 0x211, struct.pack(">BBHHBB", 0, 1, 254, 0, 0, k % 256)))
        rows.append(line(t + 0.003, 0x111, struct.pack(">hh4x", 300, -100), "T"))
    rows += [line(2.5, 0x7FF, bytes(8)), line(2.6, 0x221, bytes(3)), line(2.7, 0x311, bytes(2)), *extra]
    path.write_text("\n".join(rows) + "\n")
    return path


class InProcess:
    """The same CLI in this interpreter (no start-up cost); the exit code, stdout and stderr like run_cli's."""

    def __init__(self, capsys):
        self.capsys = capsys

    def __call__(self, *args):
        self.capsys.readouterr()
        try:
            code = main(list(args))
        except SystemExit as exc:                  # argparse usage errors
            code = exc.code
        out = self.capsys.readouterr()
        return subprocess.CompletedProcess(args, code, out.out, out.err)


@pytest.fixture
def cli_here(capsys):
    return InProcess(capsys)


def rows_of(stdout):
    return [json.loads(x) for x in stdout.splitlines() if x.startswith("{")]


def test_decode_prints_si_json_lines_and_counts(tmp_path):
    log = known_log(tmp_path / "k.log", extra=["this is not a frame"])
    p = run_cli("can", "decode", str(log))
    assert p.returncode == 0, p.stderr
    rows = rows_of(p.stdout)
    by = lambda fid: [r for r in rows if r["id"] == fid]
    m = by(0x221)[0]
    assert m["name"] == "MotionState" and m["dir"] == "rx" and m["t"] == pytest.approx(T0)
    assert m["linear_velocity_mps"] == pytest.approx(0.5) and m["angular_velocity_radps"] == 0
    cmd = by(0x111)[0]
    assert (cmd["dir"], cmd["linear_velocity_mps"], cmd["angular_velocity_radps"]) == ("tx", 0.3, -0.1)
    odo = [r for r in by(0x311) if "error" not in r]
    assert odo[0]["left_odometer_m"] == pytest.approx(123.456)
    assert odo[100]["right_odometer_m"] == pytest.approx(124.456)
    st = by(0x211)[0]
    assert (st["vehicle_state"], st["control_mode"], st["fault_code"]) == (0, 1, 0)
    assert st["battery_voltage_v"] == pytest.approx(25.4)
    errors = [r for r in rows if "error" in r]
    assert {(r["id"], r["error"].split()[0]) for r in errors} == \
        {(0x7FF, "unknown"), (0x221, "wrong"), (0x311, "wrong")}
    assert all(set(r) >= {"t", "id", "error"} for r in errors)
    assert len(rows) == 101 * 3 + 21 + 3
    summary = p.stderr.strip().splitlines()[-1]
    assert "327 frames" in summary and "324 decoded" in summary and "1 unknown_id" in summary
    assert "2 wrong_dlc" in summary and "1 bad_line" in summary


def test_decode_names_and_id_filter(tmp_path, cli_here):
    log = known_log(tmp_path / "k.log")
    p = cli_here("can", "decode", str(log), "--names", "--ids", "0x211")
    rows = rows_of(p.stdout)
    assert len(rows) == 21 and {r["id"] for r in rows} == {0x211}
    assert rows[0]["control_mode_name"] == "can" and rows[0]["vehicle_state_name"] == "normal"


def test_asc_and_blf_decode_like_candump(tmp_path, cli_here):
    log = known_log(tmp_path / "k.log")
    msgs = list(can.LogReader(str(log)))
    reference = [r.get("linear_velocity_mps") for r in rows_of(cli_here("can", "decode", str(log)).stdout)]
    for suffix in (".asc", ".blf"):
        path = tmp_path / f"k{suffix}"
        with can.Logger(str(path)) as writer:
            for m in msgs:
                writer.on_message_received(m)
        p = cli_here("can", "decode", str(path))
        assert p.returncode == 0, p.stderr
        rows = rows_of(p.stdout)
        assert len(rows) == len(msgs)
        assert [r["dir"] for r in rows] == ["rx" if m.is_rx else "tx" for m in msgs]
        assert [r.get("linear_velocity_mps") for r in rows] == pytest.approx(reference)


@pytest.mark.parametrize("make,message,commands", [
    (lambda d: d / "absent.log", "no such file", ("decode", "odometry", "calibrate")),
    (lambda d: d, "is a directory", ("decode",)),
    (lambda d: (d / "x.pcap").write_bytes(b"x") and d / "x.pcap", "unsupported log format", ("decode",)),
    (lambda d: (d / "bin.log").write_bytes(bytes(range(256)) * 4) and d / "bin.log", "not a text candump log",
     ("decode",)),
    (lambda d: (d / "junk.log").write_text("hello\nworld\n") and d / "junk.log", "no readable frames",
     ("decode", "odometry")),
    (lambda d: (d / "junk.blf").write_bytes(b"\x00" * 100) and d / "junk.blf", "not a readable .blf log",
     ("decode",)),
])
def test_unreadable_input_is_one_line_exit_1(tmp_path, make, message, commands, cli_here):
    path = make(tmp_path)
    for i, cmd in enumerate(commands):
        extra = ("--turns", "1") if cmd == "calibrate" else ()
        run = run_cli if i == 0 else cli_here        # the real entry point once, then in-process
        err = assert_clean_error(run("can", cmd, str(path), *extra))
        assert message in err


def test_odometry_from_0x311_with_the_0x221_cross_check(tmp_path, cli_here):
    p = cli_here("can", "odometry", str(known_log(tmp_path / "k.log")))
    assert p.returncode == 0, p.stderr
    pose = json.loads(p.stdout.strip().splitlines()[-1])
    assert pose["x_m"] == pytest.approx(1.0, abs=1e-6) and pose["y_m"] == pytest.approx(0.0, abs=1e-9)
    assert pose["distance_m"] == pytest.approx(1.0, abs=1e-6) and pose["yaw_rad"] == 0.0
    assert pose["motion_x_m"] == pytest.approx(1.0, abs=1e-6) and pose["odometry_frames"] == 101


def test_odometry_of_an_arc_uses_the_track_width(tmp_path, cli_here):
    b, v, w = 0.5, 0.3, 0.6
    rows = []
    for k in range(151):                          # 3 s arc, counters from non-zero power-on values
        t = k * 0.02
        left, right = 5000 + round(1000 * t * (v - w * b / 2)), -7000 + round(1000 * t * (v + w * b / 2))
        rows.append(line(t, 0x311, struct.pack(">ii", left, right)))
    log = tmp_path / "arc.log"
    log.write_text("\n".join(rows) + "\n")
    pose = json.loads(cli_here("can", "odometry", str(log), "--track-width", str(b)).stdout)
    yaw, r = w * 3.0, v / w
    assert pose["yaw_rad"] == pytest.approx(yaw, abs=3e-3)
    assert pose["x_m"] == pytest.approx(r * math.sin(yaw), abs=3e-3)
    assert pose["y_m"] == pytest.approx(r * (1 - math.cos(yaw)), abs=3e-3)
    assert_clean_error(cli_here("can", "odometry", str(log), "--track-width", "0"))


def test_odometry_without_0x311_is_an_error(tmp_path, cli_here):
    log = tmp_path / "none.log"
    log.write_text(line(0, 0x221, bytes(8)) + "\n")
    assert "no 0x311" in assert_clean_error(cli_here("can", "odometry", str(log)))


def test_calibrate_spin_in_place(tmp_path, cli_here):
    b, w, turns = 0.55, 1.0, 2
    n = round(turns * 2 * math.pi / w / 0.02)
    rows = [line(k * 0.02, 0x311, struct.pack(">ii", 1000 - round(1000 * k * 0.02 * w * b / 2),
                                               2000 + round(1000 * k * 0.02 * w * b / 2))) for k in range(n + 1)]
    log = tmp_path / "spin.log"
    log.write_text("\n".join(rows) + "\n")
    p = cli_here("can", "calibrate", str(log), "--turns", str(turns))
    assert p.returncode == 0, p.stderr
    cal = json.loads(p.stdout)
    assert cal["track_width_m"] == pytest.approx(b * (n * 0.02 * w) / (turns * 2 * math.pi), rel=2e-3)
    deg = json.loads(cli_here("can", "calibrate", str(log), "--yaw-deg", str(360 * turns)).stdout)
    assert deg["track_width_m"] == pytest.approx(cal["track_width_m"])
    assert "other way" in assert_clean_error(cli_here("can", "calibrate", str(log), "--turns", "-2"))
    assert cli_here("can", "calibrate", str(log)).returncode == 2        # --turns or --yaw-deg is required


def udp_bus(port):
    return open_bus(BusConfig(interface="udp_multicast", channel="239.74.163.2", port=port))


def test_replay_sends_only_the_recorded_direction(tmp_path, cli_here):
    log = known_log(tmp_path / "k.log")
    port = random.randint(20000, 59999)
    bus = udp_bus(port)
    try:
        p = cli_here("can", "replay", str(log), "--interface", "udp_multicast", "--port", str(port), "--fast")
        assert p.returncode == 0, p.stderr
        got = []
        while (m := bus.recv(timeout=0.5)) is not None:
            got.append(m)
    finally:
        bus.shutdown()
    ids = [m.arbitration_id for m in got]
    assert 0x111 not in ids and ids.count(0x221) == 102 and ids.count(0x311) == 102 and ids.count(0x211) == 21


def test_record_writes_received_frames(tmp_path, cli_here):
    port = random.randint(20000, 59999)
    out = tmp_path / "rec.log"
    proc = subprocess.Popen([sys.executable, "-m", "runtime.cli", "can", "record", str(out), "--interface",
                             "udp_multicast", "--port", str(port), "--seconds", "8", "--max-frames", "40"],
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    bus = udp_bus(port)
    try:
        k = 0
        while proc.poll() is None and k < 600:
            bus.send(can.Message(arbitration_id=0x221, data=struct.pack(">hh4x", k, 0), is_extended_id=False))
            k += 1
            time.sleep(0.01)
        proc.wait(timeout=10)
    finally:
        bus.shutdown()
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0 and "40 frames" in proc.stderr.read()
    rows = rows_of(cli_here("can", "decode", str(out)).stdout)
    assert len(rows) == 40 and all(r["id"] == 0x221 and r["dir"] == "rx" for r in rows)
    speeds = [r["linear_velocity_mps"] for r in rows]
    assert speeds == sorted(speeds)


def test_bench_can_prints_latency_figures(tmp_path):
    out = tmp_path / "bench.json"
    p = run_cli("bench", "can", "--frames", "30", "--warmup", "3", "--json", str(out))
    assert p.returncode == 0, p.stderr
    fig = json.loads(out.read_text())
    assert fig["frames"] == 30 and fig["lost"] == 0 and fig["hop_limit"] == 0
    for name in ("codec", "raw"):
        assert 0 < fig[f"{name}_median_us"] <= fig[f"{name}_p99_us"] <= fig[f"{name}_max_us"]
    assert "median" in p.stdout
