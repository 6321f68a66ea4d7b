"""Realtime mode across processes: `hexplore sim devices` (a child process: world, simulated base on udp_multicast
CAN with hop_limit 0, simulated VLP-16 over loopback UDP or planar scans over the scan link) and the real Runtime
here on the shared scaled clock. Every child is ended by pid in a finally; every socket is on 127.0.0.1."""
from __future__ import annotations

import json
import math
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import given, settings as hsettings, strategies as st

from drivers.scout.config import BaseConfig, BusConfig
from drivers.scout.driver import ScoutBaseDriver
from drivers.sim.harness.lockstep import RunSpec
from drivers.sim.devices import read_truth
from drivers.sim.harness.realtime import (DevicesError, RealtimeOptions, RealtimeSim, clip_trajectory, free_udp_port,
                                  random_group)
from drivers.sim.harness.outputs import place_in_map
from drivers.sim.harness.runs import consistent
from drivers.sim.scan_link import LinkError, LinkReceiver, LinkSender, decode, encode_pose, encode_scan
from drivers.sim.sim_config import SimSensorConfig
from drivers.vlp16.pipeline import Vlp16FrontEnd
from drivers.vlp16.sources import UdpSource
from runtime.app import Runtime
from runtime.clock import ScaledClock
from runtime.mapping.mapio import FREE, OCCUPIED, load_map
from runtime.messages import PlanarScan, Pose2D
from runtime.settings import Settings
from tests.conftest import REPO, assert_clean_error, run_cli

DEMO = REPO / "drivers" / "sim" / "maps" / "dm_train_img_1605_c10.yaml"


# ------------------------------------------------------------------------------------------------ helpers
def pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def processes_mentioning(text: str) -> list[int]:
    """Live processes whose command line contains ``text`` (our per-test work dir): orphans, if any."""
    found = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit() and int(entry.name) != os.getpid():
            try:
                if text in (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace"):
                    found.append(int(entry.name))
            except OSError:
                continue
    return found


def realtime(tmp_path: Path, sensor: str = "packets", speed: float = 3.0, sim_s: float = 10.0, record=None,
             **spec_kw):
    settings, sim = consistent(Settings(), SimSensorConfig(), sensor)
    spec = RunSpec(DEMO, max_sim_s=sim_s, **spec_kw)
    return RealtimeSim(spec, settings, sim, RealtimeOptions(speed=speed, work_dir=tmp_path / "rt"), record)


def run_and_reap(rt: RealtimeSim):
    try:
        return rt.run()
    finally:                                  # whatever happened, no child survives the test
        if rt.proc is not None and rt.proc.poll() is None:
            rt.proc.kill()
            rt.proc.wait()


def wall_precision(result) -> tuple[int, float]:
    """(occupied cells of the runtime's map placed in `map`, fraction of them within 2 cells of a true wall)."""
    truth = result.world.truth
    grid = result.runtime.autonomy.map.grid
    placed = place_in_map(grid.tri, grid.geometry, result.world.start, truth)
    free = (truth.tri == FREE).astype(np.uint8)
    to_wall = cv2.distanceTransform(free, cv2.DIST_L2, 3)        # cells to the nearest non-free truth cell
    occupied = placed == OCCUPIED
    return int(occupied.sum()), float(np.mean(to_wall[occupied] <= 2.0)) if occupied.any() else 0.0


def assert_ran_across_processes(result, rt: RealtimeSim, min_path_m: float = 0.5) -> None:
    traj = result.trajectory
    assert traj.shape[1] == 4 and np.all(np.diff(traj[:, 0]) > 0)
    assert traj[0, 1:] == pytest.approx(result.world.start, abs=1e-6)
    assert len(traj) >= 10 * result.sim_s, "truth trajectory at >= 10 Hz"
    path = float(np.sum(np.hypot(*np.diff(traj[:, 1:3], axis=0).T)))
    assert path >= min_path_m, "the runtime's commands moved the simulated base"
    n_occ, precision = wall_precision(result)
    assert n_occ >= 100 and precision >= 0.95, (n_occ, precision)
    assert result.curve[-1][1] > 0.2 and result.curve[-1][0] == pytest.approx(path, rel=0.05, abs=0.05)
    assert result.odometry_drift_m < 0.1
    rtx = result.realtime
    assert rtx["devices_returncode"] == 0 and rtx["devices"]["base"]["commands_received"] > 0
    assert not pid_alive(rt.proc.pid) and processes_mentioning(str(rt.dir)) == []
    assert rtx["devices"]["sim_s"] >= result.sim_s - 0.05


# ------------------------------------------------------------------------------------------------ clock, link
def test_scaled_clock_runs_n_times_faster_from_its_epoch():
    clock = ScaledClock(4.0, epoch_monotonic_s=100.0)
    assert clock.at(100.0) == 0.0 and clock.at(101.5) == pytest.approx(6.0)
    assert clock.now() == pytest.approx(4.0 * (time.monotonic() - 100.0), abs=0.05)
    fast = ScaledClock(8.0)
    t0, w0 = fast.now(), time.monotonic()
    fast.sleep(0.4)                                  # 0.4 sim s = 50 ms of wall time at 8x
    wall = time.monotonic() - w0
    assert 0.045 <= wall < 0.4 and fast.now() - t0 >= 0.4 - 1e-3
    with pytest.raises(ValueError):
        ScaledClock(0.0)


def _scan(n=720, with_t=True, seed=0):
    rng = np.random.default_rng(seed)
    ranges = rng.uniform(0.3, 4.0, n)
    ranges[rng.random(n) < 0.2] = np.nan
    no_return = np.isnan(ranges) & (rng.random(n) < 0.5)
    angles = -math.pi + (np.arange(n) + 0.5) * 2 * math.pi / n
    return PlanarScan(12.5, angles, ranges, no_return, 4.0, t_s=12.4 + np.arange(n) / n / 10 if with_t else None)


@pytest.mark.parametrize("with_t", [True, False])
def test_link_round_trip_is_bit_identical(with_t):
    scan = _scan(with_t=with_t)
    seq, back = decode(encode_scan(scan, 7))
    assert seq == 7 and back.stamp_s == scan.stamp_s and back.max_range_m == scan.max_range_m
    np.testing.assert_array_equal(back.angles_rad, scan.angles_rad)
    np.testing.assert_array_equal(back.ranges_m, scan.ranges_m)          # NaN where NaN
    np.testing.assert_array_equal(back.no_return, scan.no_return)
    assert (back.t_s is None) == (not with_t)
    if with_t:
        np.testing.assert_array_equal(back.t_s, scan.t_s)
    assert decode(encode_pose(Pose2D(3.0, 1.0, -2.0, 0.5), 9)) == (9, Pose2D(3.0, 1.0, -2.0, 0.5))


def test_link_over_loopback_counts_bad_datagrams_and_gaps():
    rx = LinkReceiver(0)
    tx = LinkSender(rx.port)
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        good = encode_scan(_scan(64), 0)
        tx.send_scan(_scan(64))
        for bad in (b"HX", b"XXXX" + good[4:], good[:4] + b"\x09" + good[5:], good[:4] + b"\x01\x07" + good[6:],
                    good[:-1], good + b"\0", good[:12] + np.float64(np.nan).tobytes() + good[20:]):
            raw.sendto(bad, ("127.0.0.1", rx.port))
        tx._seq += 3                                   # three datagrams "lost" on the way
        tx.send_pose(Pose2D(1.0, 0.1, 0.2, 0.3))
        time.sleep(0.05)
        scans = rx.read()
        poses = rx.take_poses()
    finally:
        raw.close(), tx.close(), rx.close()
    assert len(scans) == 1 and scans[0].angles_rad.size == 64 and poses == [Pose2D(1.0, 0.1, 0.2, 0.3)]
    s = rx.stats
    assert s["rejected_short"] == 1 and s["rejected_bad_magic"] == 1 and s["rejected_bad_version"] == 1
    assert s["rejected_bad_kind"] == 1 and s["rejected_bad_length"] == 2 and s["rejected_bad_stamp"] == 1
    assert s["missing"] == 3 and s["kernel_drops"] == 0


def test_link_sender_without_listener_counts_and_goes_on():
    tx = LinkSender(free_udp_port())
    try:
        for _ in range(5):
            tx.send_pose(Pose2D(0.0, 0.0, 0.0, 0.0))
    finally:
        tx.close()
    # an unconnected UDP socket gets no ICMP refusals on Linux; either way nothing raises and every send counts
    assert tx.stats["poses_sent"] + tx.stats["refused"] == 5


@hsettings(max_examples=300, deadline=None)
@given(st.binary(max_size=200), st.integers(0, 40))
def test_link_decode_fuzz_raises_only_link_error(tail, cut):
    data = encode_scan(_scan(16), 1)[:cut] + tail
    try:
        _, msg = decode(data)
    except LinkError as exc:
        assert exc.reason
    else:
        assert isinstance(msg, (PlanarScan, Pose2D))


def test_clip_trajectory_ends_at_the_run_end():
    rows = np.array([[0.0, 0, 0, 3.1], [0.05, 1, 0, -3.1], [0.10, 2, 0, -3.0]])
    out = clip_trajectory(rows, 0.075)
    assert out.shape == (3, 4) and out[-1, 0] == 0.075 and out[-1, 1] == pytest.approx(1.5)
    assert out[-1, 3] == pytest.approx(-3.05, abs=1e-9)   # interpolated across the wrap
    np.testing.assert_array_equal(clip_trajectory(rows, 1.0), rows)


# ------------------------------------------------------------------------------------------------ two processes
def test_realtime_packets_across_two_processes(tmp_path):
    # real time, not 4x: the margins must hold on a loaded 2-core machine (4x is a benchmark figure, not a test)
    rt = realtime(tmp_path, "packets", speed=1.0, sim_s=8.0, record=tmp_path / "rec")
    result = run_and_reap(rt)
    assert_ran_across_processes(result, rt)
    rtx = result.realtime
    assert rtx["speed"] == 1.0 and rtx["real_time_factor"] == pytest.approx(1.0, rel=0.1)
    lidar = rtx["lidar"]
    assert lidar["received"] >= 0.9 * 753.5 * result.sim_s, lidar          # ~754 packets per sim second
    assert lidar["kernel_drops"] == 0 and lidar["missing"] <= 0.01 * lidar["received"]
    assert rtx["devices"]["send"]["packets_sent"] >= lidar["received"]
    assert result.runtime.revolutions >= 9 * result.sim_s * 0.9
    assert 0 < rtx["control_hz"] <= 20.5 and 0 < rtx["runtime_step_hz"] <= 100.5
    # --record: what the runtime received, on the sim clock (pcap time = sim epoch + t)
    meta = json.loads((tmp_path / "rec" / "meta.json").read_text())
    assert meta["mode"] == "realtime" and meta["lidar_packets"] == lidar["received"]
    can_lines = (tmp_path / "rec" / "can.log").read_text().splitlines()
    assert any(ln.endswith(" T") for ln in can_lines) and any(ln.endswith(" R") for ln in can_lines)
    first_t = float(can_lines[0].split(")")[0].strip("("))
    assert 0 <= first_t - 1_765_600_000.0 <= result.sim_s
    ports = rtx["ports"]
    assert ports["lidar"] not in (2368, 8308) and ports["can_port"] != 43113 and ports["link"] is None


@pytest.mark.slow
def test_realtime_scan2d_with_truth_localization(tmp_path):
    rt = realtime(tmp_path, "scan2d", speed=4.0, sim_s=8.0, localization="truth")
    result = run_and_reap(rt)
    assert_ran_across_processes(result, rt)
    link = result.realtime["link"]
    assert link["scans"] >= 0.9 * 10 * result.sim_s and link["poses"] >= 0.9 * 100 * result.sim_s, link
    assert not any(k.startswith("rejected") for k in link) and link["missing"] == 0
    assert result.odometry_drift_m < 0.02                    # the true pose was the runtime's pose


def test_child_is_ended_when_the_runtime_fails(tmp_path, monkeypatch):
    calls = []
    original = Runtime.step

    def failing(self, now):
        calls.append(now)
        if len(calls) > 30:
            raise RuntimeError("a bug in a stage")
        original(self, now)

    monkeypatch.setattr(Runtime, "step", failing)
    rt = realtime(tmp_path, speed=2.0, sim_s=60.0)
    with pytest.raises(RuntimeError, match="a bug in a stage"):
        run_and_reap(rt)
    assert rt.proc.returncode == 0, "ended by SIGTERM, cleanly"
    assert not pid_alive(rt.proc.pid) and processes_mentioning(str(rt.dir)) == []


def test_a_dead_devices_process_is_an_error(tmp_path, monkeypatch):
    original = Runtime.step
    state = {"n": 0, "rt": None}

    def killing(self, now):
        state["n"] += 1
        if state["n"] == 20:
            os.kill(state["rt"].proc.pid, signal.SIGKILL)
        original(self, now)

    monkeypatch.setattr(Runtime, "step", killing)
    rt = state["rt"] = realtime(tmp_path, speed=2.0, sim_s=60.0)
    with pytest.raises(DevicesError, match="status -9"):
        run_and_reap(rt)
    assert processes_mentioning(str(rt.dir)) == []


# ------------------------------------------------------------------------------------------------ the CLI alone
def _devices(tmp_path: Path, *extra: str, speed: float = 2.0, name: str = "truth") -> tuple[subprocess.Popen, dict]:
    env = {k: v for k, v in os.environ.items() if k != "HEXPLORE_DEBUG"}
    proc = subprocess.Popen([sys.executable, "-m", "runtime.cli", "sim", "devices", "--map", str(DEMO),
                             "--speed", str(speed), "--truth-out", str(tmp_path / f"{name}.json"), *extra],
                            cwd=REPO, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env=env)
    line = proc.stdout.readline()
    assert line.startswith("ready "), (line, proc.poll())
    return proc, json.loads(line[len("ready "):])


def _reap(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.kill()
    proc.wait()


def test_devices_alone_drive_a_live_driver_and_parallel_instances_never_cross(tmp_path):
    """Two devices processes side by side, each on its own ports; a live driver drives only the first."""
    udp_a = UdpSource("127.0.0.1", data_port=0, position_port=None)
    udp_b = UdpSource("127.0.0.1", data_port=0, position_port=None)
    can_a, can_b = free_udp_port(), free_udp_port()
    group = random_group()              # the same group on purpose: the per-instance port alone must isolate
    stop_file = tmp_path / "stop"
    procs, drv = [], None
    try:
        for name, udp, port in (("a", udp_a, can_a), ("b", udp_b, can_b)):
            procs.append(_devices(tmp_path, "--lidar-port", str(udp.data_port), "--can-port", str(port),
                                  "--can-group", group, "--stop-file", str(stop_file), name=name))
        (proc, info), (proc_b, _) = procs
        assert info["lidar_port"] == udp_a.data_port and info["can_port"] == can_a and info["pid"] == proc.pid
        started = json.loads(proc.stdout.readline()[len("started "):])
        clock = ScaledClock(started["speed"], started["epoch_monotonic_s"])
        cfg = BaseConfig(bus=BusConfig(interface="udp_multicast", channel=group, port=can_a, hop_limit=0))
        drv = ScoutBaseDriver(cfg).start()
        front, revolutions, packets = Vlp16FrontEnd(), [], 0
        end = time.monotonic() + 1.5
        while time.monotonic() < end:
            drv.command(0.2, 0.0)
            batch = udp_a.read(2000, 0.02)
            packets += len(batch)
            revolutions += front.step(batch)
        drv.stop_motion()
        sim_at_stop = clock.now()
        packets_b = len(udp_b.read(100_000, 0.0))
        stop_file.write_text("")
        out, err = proc.communicate(timeout=10)
        proc_b.communicate(timeout=10)
    finally:
        if drv is not None:
            drv.close()
        udp_a.close(), udp_b.close()
        for p, _ in procs:
            _reap(p)
    assert proc.returncode == 0 and proc_b.returncode == 0, err[-500:]
    stats = json.loads(out.strip().splitlines()[-1][len("stopped "):])
    truth, truth_b = read_truth(tmp_path / "a.json"), read_truth(tmp_path / "b.json")
    traj = truth["trajectory"]
    assert truth["stats"]["base"]["commands_received"] > 20 and stats["base"]["mode"] == 1
    assert truth_b["stats"]["base"]["commands_received"] == 0 and truth_b["stats"]["base"]["mode"] == 0
    assert truth_b["stats"]["base"]["distance_m"] == 0.0
    # it stopped at the stop file: a poll away on a 2x sim clock, plus what a loaded 2-core machine adds (<= 1 s wall)
    assert sim_at_stop - 0.1 <= traj[-1, 0] <= sim_at_stop + 2.0
    forward = np.hypot(traj[-1, 1] - traj[0, 1], traj[-1, 2] - traj[0, 2])
    assert 0.15 < forward < 0.2 * traj[-1, 0] + 0.05                # moved, at most at the commanded speed
    assert packets >= 0.8 * 753.5 * 1.5 * 2.0 * 0.8 and all(r.points.x_m.size > 100 for r in revolutions[1:])
    assert len(revolutions) >= 10 and packets_b > 0                 # each sensor to its own port


def test_devices_stop_when_the_parent_closes_stdin(tmp_path):
    proc, _ = _devices(tmp_path, "--wait-start", "--lidar-port", str(free_udp_port()),
                       "--can-port", str(free_udp_port()), "--can-group", random_group(), speed=4.0)
    try:
        proc.stdin.write("now\n")
        proc.stdin.flush()
        assert proc.stdout.readline().startswith("started ")
        time.sleep(0.5)
        proc.stdin.close()                   # what a SIGKILLed parent leaves behind
        proc.wait(timeout=10)
        err = proc.stderr.read()
    finally:
        _reap(proc)
    assert proc.returncode == 0, err[-500:]
    truth = read_truth(tmp_path / "truth.json")
    assert truth["trajectory"][-1, 0] >= 1.0 and truth["stats"]["base"]["commands_received"] == 0
    send = truth["stats"]["send"]
    assert send.get("packets_refused", 0) + send.get("packets_sent", 0) >= 0.8 * 753.5 * truth["trajectory"][-1, 0]


@pytest.mark.parametrize("args, needle", [
    (["--map", "missing.yaml"], "missing.yaml"),
    (["--map", str(DEMO), "--speed", "0"], "speed"),
    (["--map", str(DEMO), "--trajectory-hz", "5"], "trajectory-hz"),
    (["--map", str(DEMO), "--can-port", "70000"], "can_port"),
])
def test_devices_cli_errors_are_one_line(args, needle):
    line = assert_clean_error(run_cli("sim", "devices", *args, timeout=60))
    assert needle in line


def test_devices_reject_a_bad_epoch(tmp_path):
    proc, _ = _devices(tmp_path, "--wait-start", "--lidar-port", str(free_udp_port()),
                       "--can-port", str(free_udp_port()), "--can-group", random_group())
    try:
        out, err = proc.communicate("soon\n", timeout=20)
    finally:
        _reap(proc)
    assert proc.returncode == 1 and "Traceback" not in err and "--wait-start" in err.strip().splitlines()[-1]


def test_hexplore_sim_realtime_writes_the_benchmark_files(tmp_path):
    out = tmp_path / "out"
    proc = run_cli("sim", "--mode", "realtime", "--map", str(DEMO), "--speed", "4", "--max-sim-s", "6",
                   "--sensor", "scan2d", "--localization", "truth", "--out", str(out), timeout=120)
    assert proc.returncode == 0, proc.stderr[-800:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["mode"] == "realtime" and summary["sensor"] == "scan2d" and summary["localization"] == "truth"
    assert summary["details"]["odometry_drift_m"] < 0.02      # the true poses came over the link
    assert summary["sim_s"] == pytest.approx(6.0, abs=0.2) and summary["path_length_m"] > 0.3
    rows = np.loadtxt(out / "trajectory.csv", delimiter=",", skiprows=1)
    assert len(rows) >= 10 * summary["sim_s"]
    assert load_map(out / "map.yaml").tri.shape[0] > 0 and (out / "map.png").exists()


def test_a_child_that_dies_before_ready_is_a_one_line_error(tmp_path, monkeypatch):
    def broken(self, ep, stderr):
        return subprocess.Popen([sys.executable, "-c", "import sys; sys.stderr.write('hexplore: error: boom\\n');"
                                 "sys.exit(3)"], stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=stderr,
                                text=True)

    monkeypatch.setattr(RealtimeSim, "_start_child", broken)
    rt = realtime(tmp_path)
    with pytest.raises(DevicesError, match="status 3 before it was ready: hexplore: error: boom"):
        run_and_reap(rt)
