"""sd_notify and the systemd watchdog (issue 11, "Proof": a loop hung on purpose stops the pings), checked on a notify
socket of the test's own: an AF_UNIX datagram socket bound here, each message stamped by the kernel on arrival
(SO_TIMESTAMPNS, CLOCK_REALTIME), so a loaded machine delays the test's reader without moving the times.

* runtime/sdnotify.py on its own: paths, abstract names, no socket, a vanished socket, WATCHDOG_USEC / WATCHDOG_PID.
* The observer (runtime/service.py) against a real ``LiveRun``'s loops (the CAN thread on a python-can virtual bus,
  the lidar ingest thread on a UDP socket), the test calling it as the tick does: each way a loop can be unhealthy
  withholds the pings, and they resume when it is healthy again.
* The whole run: a ``LiveRun`` in this process against ``hexplore sim devices`` whose main tick hangs for 3 s, then
  whose lidar thread is stopped; and ``hexplore run`` (the robot's process, robot_run's hook) from READY=1 to
  STOPPING=1 on SIGTERM.
"""
from __future__ import annotations

import os
import secrets
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import can
import numpy as np
import pytest

from drivers.sim.harness.realtime import free_udp_port
from drivers.vlp16.sources import UdpSource
from runtime.clock import MonotonicClock
from runtime.live import LiveRun
from runtime.robot_run import RunRequest, resolve_settings
from runtime.sdnotify import Notifier, notify_address, watchdog_interval_s
from runtime.service import ServiceWatchdog
from tests.conftest import REPO
from tests.test_fault_injection_live import SIM_TOML, end, live_run, start_devices

SO_TIMESTAMPNS = 35                  # linux/asm-generic/socket.h (the socket module does not name it)


class NotifySocket:
    """The test's own notify socket: every datagram as (kernel arrival stamp, [fields])."""

    def __init__(self, abstract: bool = False) -> None:
        self._dir = None
        if abstract:
            self.name = f"@hexplore-test-{secrets.token_hex(6)}"
            address = b"\0" + self.name[1:].encode()
        else:                                     # a short path: sun_path holds 108 bytes, pytest's tmp is long
            self._dir = tempfile.mkdtemp(prefix="sdn-", dir="/tmp")
            self.name = address = os.path.join(self._dir, "notify")
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(address)
        self.sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
        self.sock.settimeout(0.05)
        self.messages: list[tuple[float, list[str]]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="notify-socket", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data, anc, _, _ = self.sock.recvmsg(4096, 256)
            except (TimeoutError, socket.timeout):
                continue
            except OSError:
                return
            stamp = time.time()
            for level, kind, payload in anc:
                if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS:
                    sec, nsec = struct.unpack("qq", payload[:16])
                    stamp = sec + 1e-9 * nsec
            self.messages.append((stamp, data.decode().split("\n")))

    def times(self, field: str) -> list[float]:
        return [t for t, fields in list(self.messages) if field in fields]

    def statuses(self) -> list[tuple[float, str]]:
        return [(t, f[len("STATUS="):]) for t, fields in list(self.messages) for f in fields if f.startswith("STATUS=")]

    def wait(self, field: str, count: int, timeout_s: float) -> bool:
        end_s = time.monotonic() + timeout_s
        while time.monotonic() < end_s:
            if len(self.times(field)) >= count:
                return True
            time.sleep(0.01)
        return False

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.sock.close()
        if self._dir is not None:
            for name in os.listdir(self._dir):
                os.unlink(os.path.join(self._dir, name))
            os.rmdir(self._dir)


@pytest.fixture
def notify_socket():
    s = NotifySocket()
    try:
        yield s
    finally:
        s.close()


# ------------------------------------------------------------------------------------------- sd_notify itself
@pytest.mark.parametrize("abstract", [False, True], ids=["path", "abstract"])
def test_notify_sends_one_datagram_per_call(abstract):
    s = NotifySocket(abstract=abstract)
    try:
        n = Notifier.from_environ({"NOTIFY_SOCKET": s.name})
        assert n.enabled
        assert n.ready("warming\nup") and n.watchdog() and n.status("exploring") and n.stopping()
        assert s.wait("STOPPING=1", 1, 2.0)
        assert [m[1] for m in s.messages] == [["READY=1", "STATUS=warming up"], ["WATCHDOG=1"],
                                              ["STATUS=exploring"], ["STOPPING=1"]]
        assert (n.sent, n.errors) == (4, 0)
    finally:
        s.close()


def test_without_notify_socket_every_call_is_a_no_op():
    n = Notifier.from_environ({})
    assert not n.enabled and not n.ready() and not n.watchdog() and n.sent == 0
    assert notify_address({"NOTIFY_SOCKET": "vsock:2:1234"}) is None        # a kind this module does not speak
    wd = ServiceWatchdog.from_environ({"WATCHDOG_USEC": "1000000"})
    wd(0.0, None)                     # disabled: never looks at the run
    assert wd.ready_s is None and wd.pings == 0


def test_a_vanished_socket_is_counted_never_raised():
    s = NotifySocket()
    n = Notifier(s.name)
    s.close()                                             # the socket file is gone
    assert n.watchdog() is False and n.errors == 1 and "FileNotFoundError" in n.last_error


def test_watchdog_interval_from_watchdog_usec_and_pid():
    assert watchdog_interval_s({"WATCHDOG_USEC": "5000000"}) == 5.0
    assert watchdog_interval_s({"WATCHDOG_USEC": "5000000", "WATCHDOG_PID": str(os.getpid())}) == 5.0
    assert watchdog_interval_s({"WATCHDOG_USEC": "5000000", "WATCHDOG_PID": "1"}, pid=4242) is None   # not ours
    for bad in ({}, {"WATCHDOG_USEC": ""}, {"WATCHDOG_USEC": "0"}, {"WATCHDOG_USEC": "-5"},
                {"WATCHDOG_USEC": "5s"}, {"WATCHDOG_USEC": "1000", "WATCHDOG_PID": "x"}):
        assert watchdog_interval_s(bad) is None, bad


# ---------------------------------------------------------------------------------- the observer, loop by loop
INTERVAL_S = 0.4                     # WatchdogSec here: a ping every 0.2 s


@pytest.fixture
def loops():
    """A real LiveRun's CAN and lidar threads, started as LiveRun.run starts them; the test plays the tick."""
    settings = resolve_settings(RunRequest(config=SIM_TOML, lidar_port=free_udp_port()))
    clock = MonotonicClock()
    lidar = settings.lidar
    udp = UdpSource(lidar.bind_address, lidar.data_port, lidar.position_port, lidar.rcvbuf_bytes, clock=clock)
    channel = f"sdnotify-{secrets.token_hex(4)}"
    run = LiveRun(settings, "frontier", clock, packets=udp,
                  bus_factory=lambda: can.Bus(interface="virtual", channel=channel))
    run.driver.start()
    run.lidar.start()
    try:
        yield run
    finally:
        run.lidar.close()
        run.driver.close()
        udp.close()


def play(run: LiveRun, wd: ServiceWatchdog, seconds: float, fresh=("revolutions", "odometry", "base_feedback", "map"),
         tick_s: float = 0.01) -> None:
    """The main tick for ``seconds``: the named inputs arrive, then the observer is called with ``now``."""
    end_s = run.clock.now() + seconds
    while (now := run.clock.now()) < end_s:
        for name in fresh:
            run.runtime.health.mark(name, now)
        wd(now, run)
        time.sleep(tick_s)


def pings_between(sock: NotifySocket, t0: float, t1: float) -> list[float]:
    return [t for t in sock.times("WATCHDOG=1") if t0 <= t <= t1]


def settle(sock: NotifySocket) -> None:
    time.sleep(0.05)                 # the reader thread's last datagrams


def test_healthy_loops_ready_then_pings_at_half_the_interval_status_at_most_1hz(loops, notify_socket):
    wd = ServiceWatchdog(Notifier(notify_socket.name), INTERVAL_S)
    play(loops, wd, 2.2)
    settle(notify_socket)
    first = notify_socket.messages[0][1]
    assert first[0] == "READY=1" and first[1].startswith("STATUS=starting; ages lidar "), first
    pings = notify_socket.times("WATCHDOG=1")
    gaps = np.diff(pings)
    assert len(pings) >= 9, len(pings)                                 # 2.2 s / 0.2 s
    assert 0.19 <= np.median(gaps) <= 0.25 and gaps.max() < INTERVAL_S, gaps
    statuses = notify_socket.statuses()
    assert 2 <= len(statuses) <= 4 and np.diff([t for t, _ in statuses]).min() >= 0.95, statuses
    assert all(text.endswith("; watchdog ok") for _, text in statuses), statuses
    assert wd.withheld == 0


def test_a_late_main_tick_withholds_the_next_ping_then_they_resume(loops, notify_socket):
    wd = ServiceWatchdog(Notifier(notify_socket.name), INTERVAL_S)
    play(loops, wd, 0.6)
    t_hang = time.time()
    time.sleep(0.6)                                                    # the tick does not call: hung
    t_back = time.time()
    play(loops, wd, 0.6)
    settle(notify_socket)
    assert wd.withheld >= 1 and not pings_between(notify_socket, t_hang + 0.02, t_back + 0.005)
    resumed = pings_between(notify_socket, t_back, t_back + 0.6)
    assert resumed and resumed[0] - t_back <= 0.15, resumed           # the next check, 0.1 s later
    assert any("main tick late 0.6 s" in text for _, text in notify_socket.statuses()), notify_socket.statuses()


@pytest.mark.parametrize("missing", ["map", "revolutions"])
def test_a_stale_input_keeps_the_pings_and_is_named_in_the_status(loops, notify_socket, missing):
    """A map that stops, a lidar never seen since READY: the loops are healthy (the gate holds zero), so the
    service is not restarted, and STATUS says what it waits for."""
    wd = ServiceWatchdog(Notifier(notify_socket.name), INTERVAL_S)
    names = ("revolutions", "odometry", "base_feedback", "map")
    if missing == "map":
        play(loops, wd, 0.5)
    t_stop = time.time()
    play(loops, wd, 2.2, fresh=[n for n in names if n != missing])
    settle(notify_socket)
    timeout = loops.runtime.health.table(loops.clock.now())[missing]["timeout_s"]
    late = pings_between(notify_socket, t_stop + timeout + INTERVAL_S + 0.1, time.time())
    assert len(late) >= 3 and wd.withheld == 0                         # still pinged long after it went stale
    label = {"map": "map", "revolutions": "lidar"}[missing]
    assert any(f"waiting: {label} stale" in text and text.endswith("watchdog ok")
               for _, text in notify_socket.statuses()), notify_socket.statuses()


def test_a_stopped_lidar_thread_withholds_the_pings_at_once(loops, notify_socket):
    wd = ServiceWatchdog(Notifier(notify_socket.name), INTERVAL_S)
    play(loops, wd, 0.5)
    loops.lidar.close()
    t_dead = time.time()
    assert not loops.lidar.running
    play(loops, wd, 1.2)
    settle(notify_socket)
    assert notify_socket.times("WATCHDOG=1") and not pings_between(notify_socket, t_dead, time.time())
    assert any("lidar thread stopped" in text for _, text in notify_socket.statuses())


def test_a_can_thread_blocked_in_a_send_then_crashed(loops, notify_socket):
    """Alive but not serving its command slots (blocked for 1 s): no pings after one interval, back after; then an
    exception ends the thread: no pings."""
    wd = ServiceWatchdog(Notifier(notify_socket.name), INTERVAL_S)
    driver = loops.driver
    send_due, release, crash = driver.send_due, threading.Event(), threading.Event()

    def blocking_send_due(now):
        if crash.is_set():
            raise RuntimeError("injected")
        if not release.is_set():                     # once: the thread blocks for 1 s in this send
            release.wait(1.0)
            release.set()
        return send_due(now)

    play(loops, wd, 0.5)
    t_block = time.time()
    driver.send_due = blocking_send_due
    play(loops, wd, 1.5)
    assert driver.running and release.is_set()
    t_free = t_block + 1.0
    settle(notify_socket)
    blocked = pings_between(notify_socket, t_block + INTERVAL_S + 0.05, t_free)
    assert not blocked, blocked
    assert pings_between(notify_socket, t_free + 0.1, time.time()), "no pings once the slots were served again"
    assert any("can slots stalled" in text for _, text in notify_socket.statuses())
    crash.set()
    t_crash = time.time()
    play(loops, wd, 1.1)                                               # a STATUS at most once a second
    settle(notify_socket)
    assert driver.error is not None and not driver.running
    assert not pings_between(notify_socket, t_crash + 0.05, time.time())
    assert any("can thread crashed (RuntimeError)" in text for _, text in notify_socket.statuses())


# ----------------------------------------------------------------------------------------------- the whole run
HANG_S = 3.0
RUN_INTERVAL_S = 1.0                 # WATCHDOG_USEC=1000000: WatchdogSec=1s, a ping every 0.5 s


def test_a_hung_main_tick_stops_the_pings_and_a_stopped_lidar_thread_too(tmp_path, monkeypatch, notify_socket):
    """`hexplore run`'s loops in this process against `hexplore sim devices`, the watchdog from the environment
    systemd gives: the main tick hangs once for 3 s (no ping for longer than WatchdogSec, then they resume), then
    the lidar ingest thread is stopped (no ping after it)."""
    monkeypatch.setenv("NOTIFY_SOCKET", notify_socket.name)
    monkeypatch.setenv("WATCHDOG_USEC", str(int(RUN_INTERVAL_S * 1e6)))
    monkeypatch.delenv("WATCHDOG_PID", raising=False)
    devices, ep = start_devices(tmp_path)
    marks: dict[str, float] = {}
    try:
        run, udp = live_run(ep, max_s=60.0)
        wd = ServiceWatchdog.from_environ()
        run.observers.append(wd)
        rt = run.runtime
        step = rt.step

        def hanging_step(now: float) -> None:        # once, after 2.5 s of healthy pings: the tick stops for 3 s
            if "hang" not in marks and len(notify_socket.times("WATCHDOG=1")) >= 6:
                marks["hang"] = time.time()
                time.sleep(HANG_S)
                marks["back"] = time.time()
            step(now)

        def until(_now: float) -> bool:
            if "back" in marks and "lidar" not in marks and time.time() > marks["back"] + 2.0:
                run.lidar.close()
                marks["lidar"] = time.time()
            return "lidar" in marks and time.time() > marks["lidar"] + 2.0

        rt.step = hanging_step
        try:
            result = run.run(until=until)
        finally:
            wd.stopping(run._stop_reason or "until")
            udp.close()
    finally:
        end(devices)
    settle(notify_socket)
    assert result.end_reason == "until" and "lidar" in marks, (result.end_reason, marks)
    ready, pings = notify_socket.times("READY=1"), notify_socket.times("WATCHDOG=1")
    assert len(ready) == 1 and notify_socket.messages[0][1][0] == "READY=1"
    before = [t for t in pings if t < marks["hang"]]
    gaps = np.diff(before)
    assert len(before) >= 6 and 0.48 <= np.median(gaps) <= 0.6 and gaps.max() < RUN_INTERVAL_S, gaps
    during = [t for t in pings if marks["hang"] < t < marks["back"]]
    assert not during, during
    after = [t for t in pings if marks["back"] <= t < marks["lidar"]]
    silence = after[0] - before[-1]
    assert silence >= HANG_S - 0.05 and silence > RUN_INTERVAL_S, silence
    # the first tick after the hang works off 3 s of backlog; the pings resume within the watchdog's interval
    # (half of it failed one fresh-clone run in two on 2 busy cores)
    assert after[0] - marks["back"] < RUN_INTERVAL_S, ("the pings did not resume after the hang",
                                                        after[0] - marks["back"])
    assert np.diff(after).max() < RUN_INTERVAL_S
    assert not [t for t in pings if t > marks["lidar"]], "pinged with the lidar thread stopped"
    statuses = notify_socket.statuses()
    assert np.diff([t for t, s in statuses if not s.startswith("stopping")]).min() >= 0.95    # at most 1 Hz
    assert any("watchdog withheld: main tick late 3." in s for t, s in statuses if t >= marks["back"]), statuses
    assert any("lidar thread stopped" in s for t, s in statuses if t >= marks["lidar"]), statuses
    assert any(s.startswith("exploring; ") for _, s in statuses), statuses
    assert notify_socket.messages[-1][1] == ["STOPPING=1", "STATUS=stopping: until"]
    print(f"watchdog: pings every {1e3 * np.median(gaps):.0f} ms (max {1e3 * gaps.max():.0f}) before the hang; "
          f"{silence:.2f} s without a ping across the {HANG_S:.0f} s hang, the first "
          f"{1e3 * (after[0] - marks['back']):.0f} ms after it; none after the lidar thread stopped")


def test_hexplore_run_notifies_ready_pings_status_and_stopping_on_sigterm(tmp_path, notify_socket):
    """The robot's process (robot_run's hook) under the environment systemd gives a Type=notify service."""
    devices, ep = start_devices(tmp_path)
    env = {**{k: v for k, v in os.environ.items() if k not in ("HEXPLORE_DEBUG", "WATCHDOG_PID")},
           "PYTHONUNBUFFERED": "1", "NOTIFY_SOCKET": notify_socket.name,
           "WATCHDOG_USEC": str(int(RUN_INTERVAL_S * 1e6))}
    proc = subprocess.Popen([sys.executable, "-m", "runtime.cli", "run", "--config", str(SIM_TOML), *ep.flags(),
                             "--explorer", "frontier", "--max-s", "60", "--out", str(tmp_path / "out")],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO, env=env)
    try:
        assert notify_socket.wait("READY=1", 1, 90.0), "no READY=1"
        assert notify_socket.wait("WATCHDOG=1", 5, 10.0), notify_socket.messages
        t_sig = time.time()
        proc.send_signal(signal.SIGTERM)
        proc.wait(30)
        stdout, stderr = proc.communicate()
    finally:
        end(proc)
        end(devices)
    settle(notify_socket)
    assert proc.returncode == 0 and stdout.startswith("hexplore run: sigterm"), stderr[-2000:]
    ready = notify_socket.times("READY=1")
    pings = notify_socket.times("WATCHDOG=1")
    gaps = np.diff(pings)
    assert len(ready) == 1 and ready[0] <= pings[0] and gaps.max() < RUN_INTERVAL_S, gaps
    assert 0.48 <= np.median(gaps) <= 0.6, gaps
    stopping = notify_socket.times("STOPPING=1")
    assert len(stopping) == 1 and stopping[0] >= t_sig and stopping[0] - t_sig <= 1.0
    assert notify_socket.messages[-1][1][0] == "STOPPING=1"
    assert any(s.startswith(("armed; ", "exploring; ")) for _, s in notify_socket.statuses())
    print(f"hexplore run: READY, {len(pings)} pings every {1e3 * np.median(gaps):.0f} ms, STOPPING "
          f"{1e3 * (stopping[0] - t_sig):.0f} ms after SIGTERM")
