"""Fault injection (issue 10, "Proof"), threaded and across processes: SIGTERM, a hung main loop and a full disk
while recording, each ending in its safe state checked from the CAN frames on the bus.

`hexplore sim devices` runs in a child process (world, simulated base on udp_multicast CAN with hop_limit 0,
VLP-16 packets over loopback UDP); the runtime is `hexplore run` (a child, for SIGTERM) or its loops in this
process. A third udp_multicast bus in this process, on the run's group and port, hears every frame both sides send,
each stamped by the kernel on arrival (SO_TIMESTAMPNS, CLOCK_REALTIME): times are measured from those stamps against
``time.time()`` taken at the fault, so a loaded machine delays the test's own threads without moving the numbers.
The bounds are the issue's (zero within 200 ms, exit within 1 s); nothing is retried. Every child is ended by pid in
a ``finally``. The lock-step faults are in tests/test_fault_injection.py.
"""
from __future__ import annotations

import errno
import functools
import json
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import can
import numpy as np
import pytest

from drivers.scout import codec as c
from drivers.scout.bus import open_bus
from drivers.sim.harness.realtime import free_udp_port, random_group
from drivers.vlp16.sources import UdpSource
from runtime import recording
from runtime.clock import MonotonicClock
from runtime.live import LiveRun
from runtime.robot_run import RunRequest, resolve_settings, robot_run
from runtime.warmup import warm_up
from tests.conftest import FIXTURES, REPO
from tests.test_fault_injection import Cmd       # here Cmd.t is the kernel receive stamp (wall clock)

SMALL = FIXTURES / "closed_loop_small" / "dm_train_img_4672_c8.yaml"
SIM_TOML = REPO / "configs" / "sim.toml"
BOUND_S = 0.2          # issue 10: zero within 200 ms of the fault, on the bus
EXIT_S = 1.0           # issue 10: SIGTERM -> clean exit within 1 s


@dataclass(frozen=True)
class Endpoints:
    lidar_port: int
    can_port: int
    can_group: str

    def flags(self) -> list[str]:
        return ["--lidar-port", str(self.lidar_port), "--can-port", str(self.can_port), "--can-group", self.can_group]


def _env() -> dict:
    return {**{k: v for k, v in os.environ.items() if k != "HEXPLORE_DEBUG"}, "PYTHONUNBUFFERED": "1"}


def start_devices(tmp: Path, max_sim_s: float = 120.0) -> tuple[subprocess.Popen, Endpoints]:
    ep = Endpoints(free_udp_port(), free_udp_port(), random_group())
    proc = subprocess.Popen([sys.executable, "-m", "runtime.cli", "sim", "devices", "--map", str(SMALL),
                             *ep.flags(), "--max-sim-s", str(max_sim_s)],
                            stdout=subprocess.PIPE, stderr=open(tmp / "devices.err", "wb"), text=True, cwd=REPO,
                            env=_env())
    line = proc.stdout.readline()
    if not line.startswith("ready "):
        end(proc)
        raise AssertionError(f"devices not ready: {line!r} {(tmp / 'devices.err').read_text()[-500:]}")
    return proc, ep


def end(proc: subprocess.Popen) -> None:
    """End a child we started, by its pid: SIGTERM, then SIGKILL."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    if proc.stdout is not None:
        proc.stdout.close()


class Listener:
    """Every 0x111 on the run's udp_multicast bus, on a thread of its own, with the kernel's arrival stamps."""

    def __init__(self, ep: Endpoints) -> None:
        self.bus = can.Bus(interface="udp_multicast", channel=ep.can_group, port=ep.can_port, hop_limit=0)
        self.codec = c.ScoutCodec()
        self.commands: list[Cmd] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="fault-listener", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            msg = self.bus.recv(timeout=0.05)
            if msg is not None and msg.arbitration_id == c.MOTION_COMMAND and not msg.is_error_frame:
                s = self.codec.decode(msg).signals
                self.commands.append(Cmd(msg.timestamp, s["linear_velocity_mps"], s["angular_velocity_radps"]))

    @property
    def last(self) -> Cmd | None:
        return self.commands[-1] if self.commands else None

    def moving_now(self) -> bool:
        """The last 0x111, sent within the last 100 ms, drives."""
        last = self.last
        return last is not None and last.moving and time.time() - last.t < 0.1

    def wait_moving(self, timeout_s: float) -> bool:
        end_s = time.monotonic() + timeout_s
        while time.monotonic() < end_s:
            if self.moving_now():
                return True
            time.sleep(0.01)
        return False

    def between(self, t0: float, t1: float = float("inf")) -> list[Cmd]:
        return [m for m in list(self.commands) if t0 <= m.t <= t1]

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.bus.shutdown()


@pytest.fixture
def devices(tmp_path):
    proc, ep = start_devices(tmp_path)
    listener = Listener(ep)
    try:
        yield ep, listener
    finally:
        listener.close()
        end(proc)


def first_zero_after(listener: Listener, t0: float) -> Cmd:
    zero = next((m for m in listener.between(t0) if m.zero), None)
    assert zero is not None, f"no zero 0x111 on the bus after the fault ({len(listener.between(t0))} frames)"
    return zero


def assert_all_zero(cmds: list[Cmd], what: str) -> None:
    moving = [m for m in cmds if not m.zero]
    assert not moving, f"{what}: {len(moving)} non-zero 0x111 frames, first {moving[0]}"


def live_run(ep: Endpoints, **kw) -> tuple[LiveRun, UdpSource]:
    """The loops of `hexplore run` in this process, composed as runtime/robot_run.py composes them."""
    settings = resolve_settings(RunRequest(config=SIM_TOML, lidar_port=ep.lidar_port, can_port=ep.can_port,
                                           can_group=ep.can_group))
    warm_up("frontier", settings)
    clock = MonotonicClock()
    lidar = settings.lidar
    udp = UdpSource(lidar.bind_address, lidar.data_port, lidar.position_port, lidar.rcvbuf_bytes, clock=clock)
    return LiveRun(settings, "frontier", clock, bus_factory=lambda: open_bus(settings.base.bus), packets=udp,
                   **kw), udp


# ----------------------------------------------------------------------------------------------- SIGTERM
def test_sigterm_zero_on_the_bus_map_saved_exit_0_within_1s(devices, tmp_path):
    ep, listener = devices
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "runtime.cli", "run", "--config", str(SIM_TOML), *ep.flags(),
                             "--explorer", "frontier", "--max-s", "120", "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO, env=_env())
    try:
        assert listener.wait_moving(90.0), "hexplore run never drove"
        t_sig = time.time()
        proc.send_signal(signal.SIGTERM)
        proc.wait(30)
        exit_s = time.time() - t_sig
        stdout, stderr = proc.communicate()
    finally:
        end(proc)
    time.sleep(0.2)                                   # the listener's last frames
    assert proc.returncode == 0, stderr[-2000:]
    before = [m for m in listener.commands if m.t < t_sig]
    assert before and before[-1].moving
    zero = first_zero_after(listener, t_sig)
    assert zero.t - t_sig <= BOUND_S, f"first zero {zero.t - t_sig:.3f} s after SIGTERM"
    assert_all_zero(listener.between(zero.t), "after SIGTERM")
    assert exit_s <= EXIT_S, f"exited {exit_s:.2f} s after SIGTERM"
    summary = json.loads((out / "summary.json").read_text())
    assert summary["end_reason"] == "sigterm"
    assert (out / "map.yaml").exists() and (out / "map.png").exists()
    assert stdout.startswith("hexplore run: sigterm")
    print(f"SIGTERM: zero {1e3 * (zero.t - t_sig):.0f} ms after the signal, exit after {exit_s:.2f} s")


# ----------------------------------------------------------------------------------------------- hung loop
HANG_S = 2.0


def test_hung_main_loop_the_can_thread_goes_on_and_sends_zero_within_200ms(devices):
    ep, listener = devices
    run, udp = live_run(ep, max_s=90.0)
    rt = run.runtime
    step = rt.step
    hang: dict[str, float] = {}

    def hanging_step(now: float) -> None:             # once, while exploring and driving: the tick stops for 2 s
        if not hang and rt.supervisor.state.value == "exploring" and listener.moving_now():
            hang["start"] = time.time()
            time.sleep(HANG_S)
            hang["end"] = time.time()
        step(now)

    rt.step = hanging_step
    try:
        result = run.run(until=lambda _now: "end" in hang and time.time() > hang["end"] + 4.0)
    finally:
        udp.close()
    time.sleep(0.2)
    assert "start" in hang, f"never hung: {result.end_reason}"
    assert result.end_reason == "until"
    t0, t1 = hang["start"], hang["end"]
    before = [m for m in listener.commands if m.t < t0]
    assert before and before[-1].moving, "the robot drove when the tick hung"
    during = listener.between(t0, t1)
    gaps = np.diff([t0, *[m.t for m in during], t1])
    assert len(during) >= 0.5 * HANG_S * 50, f"the CAN thread sent {len(during)} frames in the {HANG_S} s hang"
    zero = first_zero_after(listener, t0)
    assert zero.t - t0 <= BOUND_S, f"first zero {zero.t - t0:.3f} s after the hang began"
    assert_all_zero(listener.between(zero.t, t1), "while the tick hung")
    holds = [e.detail for e in rt.events if e.kind == "hold" and e.source == "safety"]
    assert any("odometry stale" in d or "base feedback stale" in d for d in holds), holds
    assert any(m.moving for m in listener.between(t1)), "driving again after the hang"
    print(f"hung loop: zero {1e3 * (zero.t - t0):.0f} ms after the hang began; {len(during)} frames in the "
          f"{HANG_S:.0f} s hang, max gap {1e3 * gaps.max():.0f} ms")


# ----------------------------------------------------------------------------------------------- full disk
class FullDisk:
    """An opener for the recorder whose files share ``capacity`` bytes; a write beyond it raises ENOSPC."""

    def __init__(self, capacity: int) -> None:
        self.capacity, self.used, self.refused = capacity, 0, 0
        self.full_at: float | None = None            # time.time() of the first refused write

    def open(self, path, mode="wb"):
        return _DiskFile(self, open(path, mode), str(path))


class _DiskFile:
    def __init__(self, disk: FullDisk, fh, path: str) -> None:
        self.disk, self.fh, self.path = disk, fh, path

    def write(self, data) -> int:
        if self.disk.used + len(data) > self.disk.capacity:
            self.disk.refused += 1
            if self.disk.full_at is None:
                self.disk.full_at = time.time()
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), self.path)
        self.disk.used += len(data)
        return self.fh.write(data)

    def __getattr__(self, name):
        return getattr(self.fh, name)


def test_full_disk_while_recording_is_an_event_and_the_run_goes_on(devices, tmp_path, monkeypatch):
    ep, listener = devices
    disk = FullDisk(capacity=1_500_000)               # ~1.5 s of VLP-16 packets
    monkeypatch.setattr(recording, "RunRecorder", functools.partial(recording.RunRecorder, opener=disk.open))
    out, rec = tmp_path / "out", tmp_path / "rec"
    summary = robot_run(RunRequest(config=SIM_TOML, explorer="frontier", lidar_port=ep.lidar_port,
                                   can_port=ep.can_port, can_group=ep.can_group, max_s=10.0, record=rec, out=out))
    time.sleep(0.2)
    assert disk.refused >= 1, "the disk never filled"
    assert summary["end_reason"] == "max_s"
    events = [json.loads(line) for line in (out / "events.jsonl").read_text().splitlines()]
    full = [e for e in events if e["kind"] == "record_disk_full"]
    assert len(full) == 1 and full[0]["source"] == "recorder", [e["kind"] for e in events]
    assert not [e for e in events if e["kind"] in ("loop_crashed", "driver_crashed", "ingest_crashed")]
    # the run went on: 0x111 at its rate, driving, well after the recording stopped
    after = listener.between(disk.full_at + 1.0)
    assert len(after) >= 0.5 * 50 * 3, f"{len(after)} frames on the bus after the disk filled"
    assert any(m.moving for m in after), "the robot stopped driving after the disk filled"
    assert list(rec.glob("lidar-*.pcap")) and (rec / "config.json").exists()
    print(f"full disk: record_disk_full, then {len(after)} frames (driving) on the bus from 1 s after it")


# ----------------------------------------------------------------------------------------------- corrupt model
@pytest.mark.parametrize("explorer", ["dqn", pytest.param("hybrid", marks=pytest.mark.slow)])   # hybrid: lock-step
def test_corrupt_model_hexplore_run_explores_frontier_only_with_an_event(devices, tmp_path, explorer):
    ep, listener = devices
    model = tmp_path / "corrupt.onnx"
    model.write_bytes(np.random.default_rng(5).integers(0, 256, 4096, dtype=np.uint8).tobytes())
    out = tmp_path / "out"
    done = subprocess.run([sys.executable, "-m", "runtime.cli", "run", "--config", str(SIM_TOML), *ep.flags(),
                           "--explorer", explorer, "--model", str(model), "--max-s", "4", "--out", str(out)],
                          capture_output=True, text=True, cwd=REPO, env=_env(), timeout=120)
    time.sleep(0.2)
    assert done.returncode == 0 and "Traceback" not in done.stderr, done.stderr[-2000:]
    events = [json.loads(line) for line in (out / "events.jsonl").read_text().splitlines()]
    refused = [e for e in events if e["kind"] == "model_refused"]
    assert len(refused) == 1 and str(model) in refused[0]["detail"], refused
    assert json.loads((out / "summary.json").read_text())["end_reason"] == "max_s"
    assert sum(m.moving for m in listener.commands) >= 25, "frontier-only must still explore"
    assert listener.commands[-1].zero
