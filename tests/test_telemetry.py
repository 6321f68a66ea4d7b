"""Telemetry over Zenoh, end to end: `hexplore run` against `hexplore sim devices` (other processes, as on the robot)
with [telemetry] on a fresh 127.0.0.1 port, watched by real Zenoh peers of this test (multicast scouting off).

What is checked: every published message against runtime/telemetry_schema.py; the map/latest queryable; remote
commands ignored when disabled and taken when enabled; the liveliness token appearing and disappearing; loop timing
unchanged while a subscriber sleeps in its callback and a peer is killed mid-run; the telemetry's CPU share; the
[telemetry] table's refusals. The robot (``robot`` fixture) is shared with tests/test_monitor.py.
"""
from __future__ import annotations

import json
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from runtime.telemetry_config import TelemetryConfig, monitor_json5, open_session
from runtime.telemetry_schema import KEYS, SCHEMAS, validate
from drivers.sim.harness.realtime import free_udp_port
from tests.conftest import REPO
from tests.test_robot_run import _env, start_devices
from tests.test_fault_injection_live import end as stop_proc

BIG_MAP = REPO / "drivers" / "sim" / "maps" / "dm_train_img_1605_c10.yaml"     # explores for minutes
ROBOT = "sim"


def free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def telemetry_toml(tmp: Path, port: int, *, enabled: bool = True, extra: str = "", autostart: bool = True) -> Path:
    text = (REPO / "configs" / "sim.toml").read_text()
    assert 'enabled = false' in text and 'listen = ["tcp/127.0.0.1:7447"]' in text
    text = text.replace("[telemetry]\nenabled = false", f"[telemetry]\nenabled = {str(enabled).lower()}\n{extra}")
    text = text.replace('listen = ["tcp/127.0.0.1:7447"]', f'listen = ["tcp/127.0.0.1:{port}"]')
    if not autostart:
        text = text.replace("autostart = true", "autostart = false")
    path = tmp / f"telemetry_{port}.toml"
    path.write_text(text)
    return path


class Robot:
    """`hexplore sim devices` + `hexplore run` with telemetry on ``port``; ``stop()`` ends both (SIGTERM)."""

    def __init__(self, tmp: Path, map_yaml: Path = BIG_MAP, max_s: float = 150, extra: str = "",
                 enabled: bool = True, autostart: bool = True) -> None:
        tmp.mkdir(parents=True, exist_ok=True)
        self.port, self.out = free_tcp_port(), tmp / "out"
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        config = telemetry_toml(tmp, self.port, enabled=enabled, extra=extra, autostart=autostart)
        self.devices, endpoints = start_devices(map_yaml, tmp, max_sim_s=max_s + 60)
        self.proc = subprocess.Popen([sys.executable, "-m", "runtime.cli", "run", "--config", str(config),
                                      *endpoints, "--explorer", "frontier", "--max-s", str(max_s), "--linger",
                                      "--out", str(self.out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                     text=True, cwd=REPO, env=_env())
        self.result = None

    def stop(self) -> tuple[int, str, str]:
        if self.result is None:
            try:
                if self.proc.poll() is None:
                    self.proc.send_signal(signal.SIGTERM)
                out, err = self.proc.communicate(timeout=60)
                self.result = (self.proc.returncode, out, err)
            finally:
                stop_proc(self.proc)
                stop_proc(self.devices)
        return self.result

    def summary(self) -> dict:
        return json.loads((self.out / "summary.json").read_text())


class Listener:
    """A Zenoh peer of the test subscribed to hexplore/<robot>/* (JSON decoded; map: (png, attachment))."""

    def __init__(self, endpoint: str, robot: str = ROBOT) -> None:
        self.session = open_session(monitor_json5(endpoint))
        self.robot = robot
        self.messages: dict[str, list] = {}
        self.lock = threading.Lock()
        self.sub = self.session.declare_subscriber(f"hexplore/{robot}/*", self._on)

    def _on(self, sample) -> None:
        topic = str(sample.key_expr).split("/", 2)[2]
        if topic == "cmd":                  # this test's own commands
            return
        if topic == "map":
            message = (sample.payload.to_bytes(), json.loads(sample.attachment.to_bytes()))
        else:
            message = json.loads(sample.payload.to_bytes())
        with self.lock:
            self.messages.setdefault(topic, []).append((time.monotonic(), message))

    def of(self, topic: str) -> list:
        with self.lock:
            return [m for _, m in self.messages.get(topic, [])]

    def wait(self, topic: str, n: int = 1, timeout_s: float = 60.0) -> list:
        end = time.monotonic() + timeout_s
        while len(self.of(topic)) < n and time.monotonic() < end:
            time.sleep(0.05)
        got = self.of(topic)
        assert len(got) >= n, f"{len(got)} {topic} messages in {timeout_s} s; heard {sorted(self.messages)}"
        return got

    def close(self) -> None:
        self.session.close()


@pytest.fixture(scope="session")
def robot(tmp_path_factory):
    """One exploring robot (the big map keeps it exploring for minutes) with telemetry on, remote commands off."""
    r = Robot(tmp_path_factory.mktemp("telemetry_robot"))
    probe = Listener(r.endpoint)
    try:
        probe.wait("health", 1, timeout_s=120)
    except AssertionError:
        r.stop()
        raise AssertionError(f"robot telemetry never came: {r.result[2][-800:]}") from None
    finally:
        probe.close()
    yield r
    r.stop()


@pytest.fixture
def listener(robot):
    s = Listener(robot.endpoint)
    yield s
    s.close()


def decode_map(png: bytes) -> np.ndarray:
    image = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_UNCHANGED)
    assert image is not None and image.ndim == 2 and image.dtype == np.uint8
    return image


# ------------------------------------------------------------------------------------------------ the messages
def test_every_published_message_matches_its_schema(listener):
    listener.wait("map", 2, timeout_s=30)
    listener.wait("health", 2)
    for topic in ("pose", "health", "status", "goal", "path", "events"):
        messages = listener.wait(topic, 1, timeout_s=30)
        for m in messages:
            assert validate(topic, m) == [], (topic, validate(topic, m), m)
    assert set(SCHEMAS) | {"map", "map/latest", "alive", "cmd"} == set(KEYS)
    poses = listener.of("pose")
    assert len(poses) >= 10 and poses[-1]["frame"] == "odom"
    health = listener.of("health")[-1]
    assert health["supervisor_state"] == "exploring" and health["main"]["target_hz"] == 100.0
    assert health["main"]["rate_hz"] > 80 and health["lidar"]["revolutions"] > 10
    assert health["can"]["command_interval"]["n"] > 100 and health["memory"]["rss_mb"] > 50
    assert 0 < health["cpu"]["telemetry_pct"] < health["cpu"]["process_pct"]
    goal = listener.of("goal")[-1]
    assert goal["active"] and goal["source"] == "frontier" and goal["distance_m"] >= 0
    assert listener.of("status")[-1]["goal_source"] == "frontier"
    for png, meta in listener.of("map"):
        assert validate("map", meta) == [], validate("map", meta)
        tri = decode_map(png)
        assert tri.shape == (meta["height"], meta["width"]) and meta["resolution"] == 0.05
        assert set(np.unique(tri).tolist()) <= {0, 205, 254} and (tri == 254).sum() > 500
    stamps = [meta["stamp"] for _, meta in listener.of("map")]
    assert stamps == sorted(stamps) and len(set(stamps)) == len(stamps)     # only changed maps, in order


def test_the_validator_catches_a_wrong_message():
    good = {"schema": "hexplore.pose/1", "stamp_s": 1.0, "frame": "odom", "x_m": 0.0, "y_m": 0.0, "yaw_rad": 0.0}
    assert validate("pose", good) == []
    assert validate("pose", {**good, "x_m": "1"}) and validate("pose", {**good, "extra": 1})
    assert validate("pose", {k: v for k, v in good.items() if k != "yaw_rad"})
    assert validate("pose", {**good, "schema": "hexplore.pose/2"})


def test_the_queryable_answers_with_the_latest_map(robot, listener):
    listener.wait("map", 1, timeout_s=30)
    replies = list(listener.session.get(f"hexplore/{ROBOT}/map/latest", timeout=5.0))
    assert len(replies) == 1 and replies[0].ok is not None
    meta = json.loads(replies[0].ok.attachment.to_bytes())
    assert validate("map", meta) == []
    tri = decode_map(replies[0].ok.payload.to_bytes())
    assert tri.shape == (meta["height"], meta["width"])
    newest = max(m["stamp"] for _, m in listener.of("map"))
    assert meta["stamp"] >= newest - 1.01          # the latest one (or the next, published meanwhile)


def test_remote_commands_are_ignored_when_disabled(robot, listener):
    listener.wait("status", 1)
    for payload in (b'{"command": "pause"}', b"pause", b"stop"):
        listener.session.put(f"hexplore/{ROBOT}/cmd", payload)
    time.sleep(2.5)
    states = [s["state"] for s in listener.of("status")]
    assert states[-1] == "exploring" and "paused" not in states, states
    assert listener.of("health")[-1]["telemetry"]["commands_accepted"] == 0
    assert listener.of("status")[-1]["remote_commands"] is False


# ------------------------------------------------------------------------------------- loop timing under abuse
SLEEPER = """
import sys, time
from runtime.telemetry_config import monitor_json5, open_session
s = open_session(monitor_json5(sys.argv[1]))
s.declare_subscriber("hexplore/**", lambda sample: time.sleep(float(sys.argv[2])))
print("ready", flush=True)
time.sleep(600)
"""


def _peer(endpoint: str, sleep_s: float) -> subprocess.Popen:
    p = subprocess.Popen([sys.executable, "-c", SLEEPER, endpoint, str(sleep_s)], stdout=subprocess.PIPE, text=True,
                         cwd=REPO, env=_env())
    assert p.stdout.readline().strip() == "ready"
    return p


def _windows(health: list[dict]) -> list[dict]:
    """Per health window: the tick's late count, max interval and rate; the CAN slots' new overruns and lags."""
    out = []
    for a, b in zip(health, health[1:]):
        out.append({"late": b["main"]["late"], "max_ms": b["main"]["max_interval_ms"], "hz": b["main"]["rate_hz"],
                    "can_overruns": b["can"]["overruns"] - a["can"]["overruns"],
                    "can_lagged": b["can"]["lagged"] - a["can"]["lagged"]})
    return out


def test_a_sleeping_subscriber_and_a_killed_peer_leave_loop_timing_unchanged(robot, listener):
    """Windows of the same run, with and without: the peers start first (their imports load the host), then a
    subscriber sleeps 5 s in every callback while another peer is killed mid-run. A publisher that blocked would
    stall the 100 Hz tick for seconds; DROP keeps the tick and the 50 Hz CAN slots as they were."""
    before = _windows(listener.wait("health", 6, timeout_s=30))[-5:]                  # 5 windows without
    sleeper, victim = _peer(robot.endpoint, 5.0), _peer(robot.endpoint, 0.0)
    try:
        time.sleep(1.5)
        n0 = len(listener.of("health"))
        time.sleep(2.0)
        victim.kill()                                   # a peer gone mid-run, without a goodbye
        victim.wait()
        listener.wait("health", n0 + 6, timeout_s=30)
    finally:
        stop_proc(sleeper)
        stop_proc(victim)
    during = _windows(listener.of("health")[n0 - 1:])
    assert len(during) >= 6
    print("before", before, "\nduring", during)
    mean = lambda ws, k: sum(w[k] for w in ws) / len(ws)          # noqa: E731
    # A publisher that blocked on the sleeper would stall the tick for its 5 s: a window near 0 Hz with a max of
    # seconds. 70 Hz per window leaves room for a CI run where the whole suite shares 2 cores (78 Hz was read once).
    for w in during:
        assert w["max_ms"] < 100.0 and w["hz"] > 70, w
    assert mean(during, "hz") >= mean(before, "hz") - 5
    assert mean(during, "late") <= mean(before, "late") + 10
    assert mean(during, "can_lagged") <= mean(before, "can_lagged") + 5
    assert sum(w["can_overruns"] for w in during) <= sum(w["can_overruns"] for w in before) + 2
    assert max(w["max_ms"] for w in during) <= max(2 * max(w["max_ms"] for w in before), 50.0)


def test_telemetry_costs_at_most_five_percent_of_the_loops_cpu(listener):
    health = listener.wait("health", 4, timeout_s=30)[-3:]
    for h in health:
        share = h["cpu"]["telemetry_pct"] / h["cpu"]["process_pct"]
        print(f"process {h['cpu']['process_pct']} %, telemetry {h['cpu']['telemetry_pct']} % -> {share:.1%}")
        assert share <= 0.05, h["cpu"]


# ------------------------------------------------------------------------------------- commands on, liveliness
def test_remote_commands_when_enabled_pause_and_resume_and_the_token_comes_and_goes(tmp_path):
    r = Robot(tmp_path, map_yaml=BIG_MAP, max_s=60, extra="remote_commands = true")
    s = Listener(r.endpoint)
    seen: list[tuple[str, str]] = []
    try:
        import zenoh
        s.wait("status", 1, timeout_s=120)
        s.session.liveliness().declare_subscriber(
            f"hexplore/{ROBOT}/alive", lambda sample: seen.append((str(sample.key_expr), "PUT" if sample.kind == zenoh.SampleKind.PUT
                                                         else "DELETE")),
            history=True)
        tokens = list(s.session.liveliness().get(f"hexplore/{ROBOT}/alive", timeout=5.0))
        assert [str(t.ok.key_expr) for t in tokens if t.ok is not None] == [f"hexplore/{ROBOT}/alive"]
        end = time.monotonic() + 30
        while s.of("status")[-1]["state"] != "exploring" and time.monotonic() < end:
            time.sleep(0.1)
        s.session.put(f"hexplore/{ROBOT}/cmd", b'{"command": "pause"}')
        s.session.put(f"hexplore/{ROBOT}/cmd", b'{"command": "self-destruct"}')
        _wait_state(s, "paused")
        s.session.put(f"hexplore/{ROBOT}/cmd", b"resume")
        _wait_state(s, "exploring", after="paused")
        assert s.of("status")[-1]["remote_commands"] is True
        time.sleep(1.2)
        counts = s.of("health")[-1]["telemetry"]
        assert counts["commands_accepted"] == 2 and counts["commands_ignored"] == 1
        kinds = [e["kind"] for batch in s.of("events") for e in batch["events"]]
        assert kinds.count("remote_command") == 2
        assert (f"hexplore/{ROBOT}/alive", "PUT") in seen
        code, _, err = r.stop()
        assert code == 0, err[-500:]
        end = time.monotonic() + 10
        while (f"hexplore/{ROBOT}/alive", "DELETE") not in seen and time.monotonic() < end:
            time.sleep(0.05)
        assert (f"hexplore/{ROBOT}/alive", "DELETE") in seen, seen
    finally:
        s.close()
        r.stop()


def _wait_state(s: Listener, state: str, after: str | None = None, timeout_s: float = 10.0) -> None:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        states = [m["state"] for m in s.of("status")]
        if states and states[-1] == state and (after is None or after in states):
            return
        time.sleep(0.1)
    raise AssertionError(f"state never {state}: {[m['state'] for m in s.of('status')][-10:]}")


# ------------------------------------------------------------------------------------------------ the config
@pytest.mark.parametrize("kw, words", [
    ({"listen": ("tcp/0.0.0.0:7447",)}, "every interface"),
    ({"listen": ("tcp/[::]:7447",)}, "every interface"),
    ({"enabled": True}, "listen or a connect"),
    ({"robot": "a/b"}, "key chunk"),
    ({"listen": ("127.0.0.1:7447",)}, "proto/host:port"),
    ({"pose_hz": 0.0}, "pose_hz"),
])
def test_the_telemetry_table_refuses_what_would_listen_everywhere_or_break_keys(kw, words):
    with pytest.raises(ValueError, match=words):
        TelemetryConfig(**kw)
    assert TelemetryConfig(listen=("tcp/0.0.0.0:7447",), all_interfaces=True).all_interfaces


def test_the_shipped_configs_name_their_endpoints():
    from runtime.settings import load_settings
    robot, _ = load_settings(REPO / "configs" / "robot.toml")
    assert robot.telemetry.enabled and robot.telemetry.listen == ("tcp/192.168.1.10:7447",)
    assert not robot.telemetry.remote_commands and not robot.telemetry.multicast_scouting
    sim, _ = load_settings(REPO / "configs" / "sim.toml", foreign=("sim",))
    assert sim.telemetry.listen == ("tcp/127.0.0.1:7447",) and not sim.telemetry.enabled


def test_run_refuses_an_endpoint_it_cannot_listen_on_in_one_line(tmp_path):
    held = socket.socket()
    held.bind(("127.0.0.1", 0))
    held.listen()
    try:
        port = held.getsockname()[1]
        config = telemetry_toml(tmp_path, port)
        done = subprocess.run([sys.executable, "-m", "runtime.cli", "run", "--config", str(config), "--lidar-port",
                               str(free_udp_port()), "--max-s", "5", "--explorer", "frontier", "--out", str(tmp_path / "out")],
                              capture_output=True, text=True, cwd=REPO, env=_env(), timeout=120)
    finally:
        held.close()
    lines = done.stderr.strip().splitlines()
    assert done.returncode == 1 and len(lines) == 1 and "Traceback" not in done.stderr, done.stderr
    assert "zenoh" in lines[0] and f"tcp/127.0.0.1:{port}" in lines[0], lines


# ------------------------------------------------------------------------------- with and without, back to back
@pytest.mark.slow
def test_telemetry_costs_at_most_five_percent_with_and_without_in_the_same_run(tmp_path):
    """The issue's number, with and without in one run: `hexplore run`'s loops in this process exploring the big
    map against `hexplore sim devices`, a `hexplore monitor` subscribed from another process, and the publisher
    paused and resumed in 1 s windows in ABBA order (on off off on, ...): the workload drifts as the robot explores,
    returns and parks, and ABBA cancels a linear drift that plain alternation (on off on off) turns into a bias of
    several percent. This process's CPU (all its threads: the loops, the publisher, zenoh) per window."""
    from runtime.telemetry import attach
    from tests.test_fault_injection_live import Endpoints, live_run, random_group
    ep = Endpoints(free_udp_port(), free_udp_port(), random_group())
    devices = subprocess.Popen([sys.executable, "-m", "runtime.cli", "sim", "devices", "--map", str(BIG_MAP),
                                *ep.flags(), "--max-sim-s", "300"], stdout=subprocess.PIPE,
                               stderr=subprocess.DEVNULL, text=True, cwd=REPO, env=_env())
    assert devices.stdout.readline().startswith("ready ")
    port = free_tcp_port()
    run, udp = live_run(ep, max_s=200.0, linger=True)      # explores ~30-60 s, then stays up parked
    telemetry = attach(run, TelemetryConfig(enabled=True, robot=ROBOT, listen=(f"tcp/127.0.0.1:{port}",)))
    watcher = subprocess.Popen([sys.executable, "-m", "runtime.cli", "monitor", "--connect", f"tcp/127.0.0.1:{port}",
                                "--robot", ROBOT, "--max-s", "180"], stdout=subprocess.DEVNULL,
                               stderr=subprocess.DEVNULL, cwd=REPO, env=_env())
    windows: list[tuple[bool, float, float]] = []          # (telemetry on, CPU s, wall s)
    state: dict = {}

    def until(_now: float) -> bool:
        t, c = time.monotonic(), time.process_time()
        if not state:
            state.update(next=t + 10.0)                      # warm: the monitor connects, the robot drives off
        elif t >= state["next"]:
            if "t0" in state:
                windows.append((not telemetry.paused, c - state["c0"], t - state["t0"]))
                telemetry.paused = len(windows) % 4 in (1, 2)       # the next window: on off off on on off off on
            state.update(next=t + 1.0, t0=t, c0=c)
        return len(windows) >= 64
    try:
        result = run.run(until=until)
    finally:
        telemetry.close()
        udp.close()
        stop_proc(watcher)
        stop_proc(devices)
    assert result.end_reason == "until" and run.runtime.autonomy.travelled_m > 5.0
    assert [on for on, _, _ in windows[:8]] == [True, False, False, True] * 2
    share = [100 * c / w for _, c, w in windows]                    # % of a core
    blocks = [windows[i:i + 4] for i in range(0, len(windows), 4)]
    costs = []                       # per ABBA block: (on - off) / off, drift-free to first order
    for b in blocks:
        on = sum(c for e, c, _ in b if e) / sum(w for e, _, w in b if e)
        off = sum(c for e, c, _ in b if not e) / sum(w for e, _, w in b if not e)
        costs.append((on - off) / off)
    mean = sum(costs) / len(costs)
    se = (sum((x - mean) ** 2 for x in costs) / (len(costs) - 1) / len(costs)) ** 0.5
    print(f"windows (% of a core) {[round(v, 1) for v in share]}: telemetry costs {100 * mean:+.1f} % "
          f"(standard error {100 * se:.1f} %, {len(costs)} ABBA blocks) of the loops' CPU; self-accounted "
          f"{telemetry._inline_cpu_s:.2f} s in the tick, {telemetry._worker_cpu_s:.2f} s encoding maps")
    assert len(costs) == 16 and min(share) > 1.0
    assert mean <= 0.05


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="per-thread names and schedstat are Linux's")
def test_zenoh_thread_cpu_counts_from_first_sight_and_never_goes_back():
    """A health window once read 6 % telemetry CPU where the hook and encoder used 0.7 %: a zenoh thread listed
    late put its whole life into that window. Counted from first sight, it cannot; an exiting thread takes nothing
    back."""
    import ctypes
    from runtime.telemetry import ZenohThreadsCpu
    libc = ctypes.CDLL(None)
    named, go, done, leave = threading.Event(), threading.Event(), threading.Event(), threading.Event()

    def busy(seconds: float) -> None:
        end = time.thread_time() + seconds
        while time.thread_time() < end:
            pass

    def zenoh_like() -> None:
        libc.prctl(15, b"rx-test", 0, 0, 0)          # PR_SET_NAME: the name zenoh's runtime threads carry
        busy(0.3)                                    # before anyone looks: not counted
        named.set()
        go.wait(10)
        busy(0.3)
        done.set()
        leave.wait(10)                               # alive until it has been looked at

    cpu = ZenohThreadsCpu()
    t = threading.Thread(target=zenoh_like)
    t.start()
    assert named.wait(10)
    assert cpu() == 0.0                              # first sight: its 0.3 s so far stays out
    go.set()
    assert done.wait(10)
    seen = cpu()
    assert 0.25 <= seen <= 0.5
    leave.set()
    t.join(10)
    assert seen <= cpu() <= seen + 0.01              # it exited: nothing subtracted (its last wake-up may add µs)
