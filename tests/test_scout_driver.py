"""The live driver (its I/O thread) against the simulated base running in real time: on a `virtual` bus in one
process, through buses that raise (CanOperationError, ENOBUFS, bus-off, failed reopen), and across processes over
`udp_multicast` (hop_limit 0)."""
from __future__ import annotations

import errno
import itertools
import json
import random
import subprocess
import sys
import time

import can
import pytest

from drivers.scout.config import BaseConfig, BusConfig
from drivers.scout.driver import ScoutBaseDriver
from drivers.sim.scout_base import SimBaseThread, SimulatedScoutBase
from runtime.messages import Event, Pose2D
from tests.conftest import REPO

_channels = itertools.count()
FAST_REOPEN = dict(reopen_backoff_min_s=0.05, reopen_backoff_max_s=0.2)


def wait_for(cond, timeout_s=5.0):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.01)
    return False


class FlakyBus:
    """A real virtual bus that raises on chosen calls, like a SocketCAN bus that loses the interface."""

    def __init__(self, channel, fail_send_at=None, fail_recv_at=None, recv_error=None):
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.sends = self.recvs = 0
        self.fail_send_at, self.fail_recv_at = fail_send_at, fail_recv_at
        self.recv_error = recv_error or OSError(errno.ENOBUFS, "No buffer space available")
        self.closed = False

    def send(self, msg, timeout=None):
        self.sends += 1
        if self.sends == self.fail_send_at:
            raise can.CanOperationError("Failed to transmit: Network is down [Error Code 100]")
        self.bus.send(msg)

    def recv(self, timeout=None):
        self.recvs += 1
        if self.recvs == self.fail_recv_at:
            raise self.recv_error
        return self.bus.recv(timeout)

    def shutdown(self):
        self.closed = True
        self.bus.shutdown()


@pytest.fixture
def sim_on_virtual():
    started = []

    def make(channel):
        bus = can.Bus(interface="virtual", channel=channel)
        runner = SimBaseThread(SimulatedScoutBase(bus)).start()
        started.append((runner, bus))
        return runner
    yield make
    for runner, bus in started:
        runner.close()
        bus.shutdown()
        assert runner.error is None


def kinds(items):
    return [e.kind for e in items if isinstance(e, Event)]


def test_live_driver_drives_the_simulated_base(sim_on_virtual):
    channel = f"drv-{next(_channels)}"
    runner = sim_on_virtual(channel)
    drv = ScoutBaseDriver(BaseConfig(bus=BusConfig(interface="virtual", channel=channel))).start()
    try:
        assert wait_for(lambda: drv.stage.mode_confirmed, 3.0)
        end = time.monotonic() + 1.2
        while time.monotonic() < end:
            drv.command(0.4, 0.0)
            time.sleep(0.05)
        drv.stop_motion()
        time.sleep(0.4)
    finally:
        drv.close()
    out = drv.drain()
    assert drv.error is None and "can_mode" in kinds(out)
    with runner.lock:
        x_true = runner.base.x_m
        last_cmd = runner.base.last_command
    poses = [m for m in out if isinstance(m, Pose2D)]
    assert x_true > 0.25 and poses and poses[-1].x_m == pytest.approx(x_true, abs=0.02)
    assert last_cmd == (0.0, 0.0), "close() sends zero"
    stamps = [p.stamp_s for p in poses]
    assert stamps == sorted(stamps) and len(set(stamps)) > 0.9 * len(stamps), "stamped on arrival, not per tick"


def test_bus_errors_reopen_with_backoff_and_re_enter_can_mode(sim_on_virtual):
    channel = f"drv-{next(_channels)}"
    sim_on_virtual(channel)
    plan = iter([dict(fail_send_at=15), "refuse", dict(fail_recv_at=60),
                 dict(fail_recv_at=40, recv_error=can.CanOperationError("bus-off")), {}])
    buses = []

    def factory():
        step = next(plan, {})
        if step == "refuse":
            raise can.CanInitializationError("can0: No such device")
        buses.append(FlakyBus(channel, **step))
        return buses[-1]

    drv = ScoutBaseDriver(BaseConfig(bus=BusConfig(interface="virtual", channel=channel), **FAST_REOPEN),
                          bus_factory=factory).start()
    try:
        assert wait_for(lambda: len(buses) == 4 and drv.stage.mode_confirmed, 8.0)
        drv.command(0.2, 0.0)
        time.sleep(0.2)
    finally:
        drv.close()
    out = drv.drain()
    k = kinds(out)
    assert drv.error is None
    assert k.count("bus_error") == 3 and k.count("bus_reopen_failed") == 1 and k.count("bus_reopened") == 3
    assert k.count("can_mode") == 4, "CAN mode re-entered after every reopen"
    details = [e.detail for e in out if isinstance(e, Event) and e.kind == "bus_error"]
    assert "CanOperationError" in details[0] and "No buffer space" in details[1] and "bus-off" in details[2]
    assert all(b.closed for b in buses) and drv.stage.stats.bus_errors == 3


def test_bus_off_error_frame_reopens(sim_on_virtual):
    channel = f"drv-{next(_channels)}"
    sim_on_virtual(channel)
    drv = ScoutBaseDriver(BaseConfig(bus=BusConfig(interface="virtual", channel=channel), **FAST_REOPEN)).start()
    other = can.Bus(interface="virtual", channel=channel)
    try:
        assert wait_for(lambda: drv.stage.mode_confirmed, 3.0)
        other.send(can.Message(arbitration_id=0x40, is_error_frame=True, is_extended_id=True, dlc=8,
                               data=bytes(8)))
        assert wait_for(lambda: drv.reopens == 1 and drv.stage.mode_confirmed, 3.0)
    finally:
        other.shutdown()
        drv.close()
    k = kinds(drv.drain())
    assert "bus_error" in k and "bus_reopened" in k


def test_cross_process_over_udp_multicast():
    port = random.randint(20000, 59999)
    proc = subprocess.Popen([sys.executable, "-m", "drivers.sim.scout_base", "--port", str(port), "--seconds", "20"],
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "ready"
        cfg = BaseConfig(bus=BusConfig(interface="udp_multicast", channel="239.74.163.2", port=port, hop_limit=0))
        drv = ScoutBaseDriver(cfg).start()
        try:
            assert wait_for(lambda: drv.stage.mode_confirmed, 5.0)
            end = time.monotonic() + 1.5
            while time.monotonic() < end:
                drv.command(0.4, 0.3)
                time.sleep(0.05)
            drv.stop_motion()
            time.sleep(0.5)
        finally:
            drv.close()
        proc.terminate()
        stdout, stderr = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    truth = json.loads(stdout.strip().splitlines()[-1])
    pose = drv.stage.odometry.pose
    assert truth["error"] is None and truth["mode"] == 1 and truth["commands_received"] > 50
    assert truth["distance_m"] > 0.3
    assert pose.x_m == pytest.approx(truth["x_m"], abs=0.02) and pose.y_m == pytest.approx(truth["y_m"], abs=0.02)
    assert pose.yaw_rad == pytest.approx(truth["yaw_rad"], abs=0.02)
    assert drv.stage.stats.rx_host_frames > 0, "udp_multicast loops our own frames back; they are skipped"


def _thread_nice(drv: ScoutBaseDriver) -> int:
    tid = drv._thread.native_id
    with open(f"/proc/self/task/{tid}/stat") as fh:
        return int(fh.read().rsplit(")", 1)[1].split()[16])       # field 19: nice


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="per-thread nice is Linux's")
def test_the_io_thread_runs_at_a_lower_nice_or_says_why_not(sim_on_virtual, monkeypatch):
    import os
    channel = f"drv-{next(_channels)}"
    sim_on_virtual(channel)
    process_nice = os.getpriority(os.PRIO_PROCESS, 0)
    drv = ScoutBaseDriver(BaseConfig(bus=BusConfig(interface="virtual", channel=channel))).start()
    try:
        assert wait_for(lambda: drv.stage.mode_confirmed, 3.0)
        refused = [e for e in drv.drain() if isinstance(e, Event) and e.kind == "thread_priority_refused"]
        if refused:                                   # an unprivileged test run: the event, and the process's nice
            assert _thread_nice(drv) == process_nice and "nice -10 for the CAN thread" in refused[0].detail
        else:
            assert _thread_nice(drv) == max(-20, process_nice - 10)
    finally:
        drv.close()

    def refuse(*_):
        raise PermissionError(1, "Operation not permitted")
    monkeypatch.setattr(os, "setpriority", refuse)     # the system's refusal: one event, the thread still runs
    drv = ScoutBaseDriver(BaseConfig(bus=BusConfig(interface="virtual", channel=channel))).start()
    try:
        assert wait_for(lambda: drv.stage.mode_confirmed, 3.0)
    finally:
        drv.close()
    events = [e for e in drv.drain() if isinstance(e, Event) and e.kind == "thread_priority_refused"]
    assert drv.error is None and len(events) == 1 and "Operation not permitted" in events[0].detail
