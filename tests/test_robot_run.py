"""`hexplore run` end to end: the robot's process against `hexplore sim devices` in another process, over UDP
(VLP-16 packets) and udp_multicast CAN (hop_limit 0), exactly as on the robot; and its refusals."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from drivers.sim.harness.realtime import free_udp_port, random_group
from drivers.sim.harness.outputs import coverage, place_in_map
from runtime.mapping.grid_io import load_grid
from runtime.mapping.mapio import load_map
from tests.conftest import FIXTURES, REPO
from tests.test_fault_injection_live import end as stop

SMALL_MAP = FIXTURES / "closed_loop_small" / "dm_train_img_4672_c8.yaml"


def _env() -> dict:
    return {**{k: v for k, v in os.environ.items() if k != "HEXPLORE_DEBUG"}, "PYTHONUNBUFFERED": "1"}


def start_devices(map_yaml: Path, tmp: Path, max_sim_s: float = 300.0):
    lidar, can_port, group = free_udp_port(), free_udp_port(), random_group()
    cmd = [sys.executable, "-m", "runtime.cli", "sim", "devices", "--map", str(map_yaml), "--lidar-port", str(lidar),
           "--can-port", str(can_port), "--can-group", group, "--max-sim-s", str(max_sim_s),
           "--truth-out", str(tmp / "truth.json")]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=open(tmp / "devices.err", "wb"), text=True,
                            cwd=REPO, env=_env())
    line = proc.stdout.readline()
    assert line.startswith("ready "), f"devices not ready: {line!r} {(tmp / 'devices.err').read_text()[-500:]}"
    return proc, ["--lidar-port", str(lidar), "--can-port", str(can_port), "--can-group", group]


def hexplore_run(args: list[str], timeout_s: float) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "runtime.cli", "run", *args], capture_output=True, text=True,
                          cwd=REPO, env=_env(), timeout=timeout_s)


def runtime_coverage(out: Path, map_yaml: Path) -> float:
    truth = load_map(map_yaml)
    tri, geometry = load_grid(out / "map.yaml")
    return coverage(place_in_map(tri, geometry, truth.start, truth), truth.tri == 254)


def test_run_explores_a_small_map_against_sim_devices_over_udp_and_multicast_can(tmp_path):
    devices, endpoints = start_devices(SMALL_MAP, tmp_path)
    try:
        done = hexplore_run(["--config", "configs/sim.toml", *endpoints, "--explorer", "frontier", "--max-s", "120",
                             "--out", str(tmp_path / "out")], timeout_s=240)
    finally:
        stop(devices)
    assert done.returncode == 0, done.stderr
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["end_reason"] == "done" and summary["supervisor_state"] == "done"
    assert summary["explorer_done"]["reason"] in ("coverage", "no_frontier")
    assert runtime_coverage(tmp_path / "out", SMALL_MAP) >= 0.95
    # back at the start: the return is reported apart from the exploration
    assert summary["return_m"] is not None and 0 < summary["return_m"] < summary["odometry_path_m"]
    assert summary["exploration_s"] > 0 and summary["return_s"] > 0
    interval = summary["command_interval"]
    assert interval["n"] > 200
    assert interval["p99_ms"] <= 25.0 and interval["max_ms"] <= 60.0
    assert summary["lidar"]["drops"] == 0 and summary["lidar"]["revolutions"] > 30
    assert 0 < summary["memory"]["peak_rss_mb"] <= 300
    events = [json.loads(line) for line in (tmp_path / "out" / "events.jsonl").read_text().splitlines()]
    kinds = [e["kind"] for e in events]
    assert "can_mode" in kinds and "returned" in kinds
    assert "late_compile" not in kinds and "warmup_child_failed" not in kinds    # every kernel was warmed
    assert all(set(e) == {"t", "source", "kind", "detail", "severity"} for e in events)
    meta = load_map(tmp_path / "out" / "map.yaml")
    assert set(map(int, set(meta.tri.ravel().tolist()))) <= {0, 205, 254}
    assert done.stdout.startswith("hexplore run: done")


def test_run_without_autostart_waits_for_the_operator_then_sigterm_stops_it_cleanly(tmp_path):
    config = tmp_path / "robot_sim.toml"
    config.write_text((REPO / "configs" / "sim.toml").read_text().replace("autostart = true", "autostart = false"))
    devices, endpoints = start_devices(SMALL_MAP, tmp_path)
    try:
        proc = subprocess.Popen([sys.executable, "-m", "runtime.cli", "run", "--config", str(config), *endpoints,
                                 "--explorer", "frontier", "--out", str(tmp_path / "out")],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO, env=_env())
        try:
            events = tmp_path / "out" / "events.jsonl"
            end = time.monotonic() + 60
            while time.monotonic() < end and "can_mode" not in (events.read_text() if events.exists() else ""):
                time.sleep(0.2)
            time.sleep(1.5)                 # armed, CAN mode, no operator start: it must not move
            proc.send_signal(signal.SIGTERM)
            t0 = time.monotonic()
            out, err = proc.communicate(timeout=30)
            exit_s = time.monotonic() - t0
        finally:
            stop(proc)
    finally:
        stop(devices)
    assert proc.returncode == 0, err
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["end_reason"] == "sigterm" and summary["supervisor_state"] == "armed"
    assert summary["odometry_path_m"] < 0.01                  # never moved without an operator start
    assert (tmp_path / "out" / "map.yaml").exists()
    assert exit_s < 5.0                                       # the 1 s is measured in the fault tests


@pytest.mark.parametrize("args, words", [
    (["--config", "configs/robot.toml", "--can-port", "40000"], "udp_multicast"),
    (["--config", "configs/sim.toml", "--lidar-port", "99999"], "port"),
    (["--config", "configs/sim.toml", "--max-s", "nan"], "max-s"),
    (["--config", "configs/sim.toml", "--explorer", "nosuch"], "nosuch"),
    (["--config", "/nonexistent.toml"], "nonexistent"),
])
def test_run_refuses_bad_flags_in_one_line(args, words):
    done = hexplore_run(args, timeout_s=60)
    assert done.returncode != 0
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and words in lines[0] and "Traceback" not in done.stderr, done.stderr


@pytest.mark.slow
def test_ten_minutes_with_hybrid_stay_under_300_mb_without_growth(tmp_path):
    """The issue's memory bound: peak RSS <= 300 MB after 10 minutes with hybrid on the CPU provider, and RSS at
    10 minutes within 10 MB of RSS at 2 minutes."""
    big = REPO / "drivers" / "sim" / "maps" / "dm_train_img_1605_c10.yaml"
    devices, endpoints = start_devices(big, tmp_path, max_sim_s=900)
    try:       # explores the map (a few minutes), returns, then lingers parked: the loops run for the whole 10 min
        done = hexplore_run(["--config", "configs/sim.toml", *endpoints, "--explorer", "hybrid", "--max-s", "600",
                             "--linger", "--out", str(tmp_path / "out")], timeout_s=700)
    finally:
        stop(devices)
    assert done.returncode == 0, done.stderr
    memory = json.loads((tmp_path / "out" / "summary.json").read_text())["memory"]
    assert memory["peak_rss_mb"] <= 300
    timeline = dict((t, m) for t, m in memory["timeline"])
    at2 = next(m for t, m in sorted(timeline.items()) if t >= 120)
    last = sorted(timeline.items())[-1]
    assert last[0] >= 590 and abs(last[1] - at2) <= 10
