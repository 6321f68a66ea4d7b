"""Realtime mode: the simulated devices in a child process, the runtime here, talking as on the robot.

``RealtimeSim.run()`` starts ``python -m runtime.cli sim devices ... --wait-start`` (drivers/sim/devices.py) with
per-instance endpoints: the VLP-16 packets come to a ``UdpSource`` on an ephemeral 127.0.0.1 port (kernel receive
stamps), planar scans and truth poses (when used) to a ``LinkReceiver`` on another, and the base's CAN runs on
``udp_multicast`` (``hop_limit`` 0) on a freshly allocated port and a random group, so parallel runs never cross.
Once the child prints ``ready``, this side picks the sim epoch (a CLOCK_MONOTONIC instant) and writes it to the
child's stdin: both processes then run on ``ScaledClock(speed, epoch)``, one sim clock ``--speed`` times faster
than the wall. The same live loops as ``hexplore run`` (runtime/live.py: the lidar ingest thread, the CAN driver thread, the
paced main tick) run until the explorer is Done, the budget is spent or the child dies;
the child is then ended by its pid (SIGTERM, SIGKILL if it lingers) in a ``finally``, its truth file (true
trajectory, collisions, its own loop statistics) is read back, and the result is the lock-step run's
``RunResult`` (plus ``realtime``: clocks, lag, drops), so the same writer serves both modes.

What differs from lock-step, on purpose: the travel budget is the runtime's odometry (the true path is known only
afterwards), and the coverage curve is sampled against sim time here and mapped to true path length once the
trajectory is back.
"""
from __future__ import annotations

import dataclasses
import json
import math
import os
import queue
import secrets
import shutil
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from drivers.scout.bus import open_bus
from drivers.scout.config import BusConfig
from drivers.vlp16.packets import DATA_PORT
from drivers.vlp16.sources import Packet, UdpSource
from runtime.app import Runtime
from runtime.clock import MonotonicClock, ScaledClock
from runtime.live import LiveRun
from runtime.config import to_dict
from runtime.frames import Transform2D
from runtime.settings import Settings
from runtime.warmup import warm_up

from drivers.sim.harness.lockstep import SIM_EPOCH_S, Recorder, RunResult, RunSpec, simulator_settings
from drivers.sim.devices import read_truth
from drivers.sim.harness.recording import RecordingBus
from drivers.sim.harness.outputs import coverage, place_in_map
from drivers.sim.scan_link import LinkReceiver
from drivers.sim.sim_config import SimSensorConfig
from drivers.sim.world import Collision, World

_TOH_PERIOD_US = {0x37: 1327.104, 0x39: 663.552}     # packet period by return mode (strongest, dual)


class DevicesError(RuntimeError):
    """The devices process could not start, or ended before the run did; one line, with its last words."""


@dataclass(frozen=True)
class RealtimeOptions:
    speed: float = 1.0
    ready_timeout_s: float = 120.0     # wall: the child's imports and kernel compiles (a cold numba cache is slow)
    stop_timeout_s: float = 10.0       # wall: SIGTERM to exit before SIGKILL
    start_margin_s: float = 0.05       # wall: the epoch lies this far ahead of the handshake
    work_dir: Path | None = None       # the truth file and the child's stderr; a temporary folder when None

    def __post_init__(self) -> None:
        if not self.speed > 0:
            raise ValueError(f"speed must be > 0 (got {self.speed})")


@dataclass
class RealtimeResult(RunResult):
    realtime: dict = field(default_factory=dict)    # speed, clocks, both sides' lag, drops, the child's stats


class ScaledPacketSource:
    """A ``UdpSource`` on host monotonic time, restamped onto the sim clock: the kernel's receive stamps stay
    exact at any speed (a late read does not make a packet late). Counts packets missing from the stream by the
    gaps in their own timestamps (``stats['missing']``), besides the socket's ``kernel_drops``."""

    def __init__(self, udp: UdpSource, clock: ScaledClock, on_packet=None) -> None:
        self.udp, self.clock, self.on_packet = udp, clock, on_packet
        self.gaps: Counter[str] = Counter()
        self._last_toh: int | None = None

    @property
    def stats(self) -> dict:
        return {"kernel_drops": 0, "missing": 0, **self.udp.stats, **self.gaps}

    def read(self, max_packets: int, timeout_s: float) -> list[Packet]:
        out = []
        for p in self.udp.read(max_packets, timeout_s / self.clock.speed):
            stamp = self.clock.at(p.stamp_s)
            self._note_gap(p.payload)
            if self.on_packet is not None:
                self.on_packet(p.payload, stamp)
            out.append(Packet(stamp, p.payload, DATA_PORT))
        return out

    def _note_gap(self, payload: bytes) -> None:
        if len(payload) != 1206:
            return
        toh = struct.unpack_from("<I", payload, 1200)[0]
        period = _TOH_PERIOD_US.get(payload[1204])
        if self._last_toh is not None and period is not None:
            d = (toh - self._last_toh) % 3_600_000_000
            if d > 1_000_000:
                self.gaps["toh_jumps"] += 1
            elif d > 1.5 * period:
                self.gaps["missing"] += int(round(d / period)) - 1
        self._last_toh = toh

    def close(self) -> None:
        self.udp.close()


def truth_feeder(runtime: Runtime, link: LinkReceiver | None, drain_link: bool):
    """Before each tick: truth poses from the link (``--localization truth``; packets mode reads the link here,
    nobody else does). None when there is nothing to feed."""
    if link is None:
        return None

    def feed(now: float) -> None:
        if drain_link:
            link.read()
        for pose in link.take_poses():
            runtime.add_pose(pose)
    return feed


class _Monitor:
    """The live run's stop condition; samples coverage against sim time on the way."""

    def __init__(self, spec: RunSpec, runtime: Runtime, proc: subprocess.Popen, world: World) -> None:
        self.spec, self.runtime, self.proc, self.world = spec, runtime, proc, world
        self.truth_free = world.truth.tri == 254
        self.samples: list[tuple[float, float]] = []       # (sim t, coverage)
        self.termination = "budget"
        self.child_exit: int | None = None
        self._next_cov = 0.0

    def __call__(self, now: float) -> bool:
        if now >= self._next_cov - 1e-9:
            self.sample(now)
            self._next_cov += self.spec.coverage_period_s
        if self.runtime.done is not None:
            self.termination = self.runtime.done.reason
            return True
        if self.runtime.autonomy.travelled_m >= self.spec.max_distance_m or now >= self.spec.max_sim_s:
            return True
        self.child_exit = self.proc.poll()
        return self.child_exit is not None

    def sample(self, now: float) -> None:
        snap = self.runtime.autonomy.snapshot
        cov = 0.0 if snap is None else coverage(place_in_map(snap.tri, snap.geometry, self.world.start,
                                                             self.world.truth), self.truth_free)
        self.samples.append((now, cov))


class _Lines:
    """The child's stdout, line by line, on a thread (so waiting for 'ready' can time out)."""

    def __init__(self, stream) -> None:
        self.lines: queue.Queue[str | None] = queue.Queue()
        self._thread = threading.Thread(target=self._pump, args=(stream,), daemon=True, name="devices-stdout")
        self._thread.start()

    def _pump(self, stream) -> None:
        for line in stream:
            self.lines.put(line.rstrip("\n"))
        self.lines.put(None)

    def wait_for(self, prefix: str, timeout_s: float) -> str | None:
        end = time.monotonic() + timeout_s
        while (left := end - time.monotonic()) > 0:
            try:
                line = self.lines.get(timeout=left)
            except queue.Empty:
                return None
            if line is None:
                return None
            if line.startswith(prefix):
                return line[len(prefix):]
        return None


def free_udp_port() -> int:
    """A UDP port nobody holds on this host right now (for the per-instance udp_multicast CAN bus)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def random_group() -> str:
    """An administratively scoped IPv4 group of our own (the port already isolates; this is belt and braces)."""
    return f"239.255.{1 + secrets.randbelow(254)}.{1 + secrets.randbelow(254)}"


@dataclass
class _Endpoints:
    """This run's sockets and bus; the child is told their numbers."""
    udp: UdpSource
    link: LinkReceiver | None
    can_group: str
    can_port: int

    def ports(self) -> dict:
        return {"lidar": self.udp.data_port, "link": self.link.port if self.link else None,
                "can_group": self.can_group, "can_port": self.can_port}

    def close(self) -> None:
        self.udp.close()
        if self.link is not None:
            self.link.close()


class RealtimeSim:
    def __init__(self, spec: RunSpec, settings: Settings, sim: SimSensorConfig,
                 options: RealtimeOptions = RealtimeOptions(), record_dir: Path | None = None) -> None:
        self.spec, self.settings, self.sim, self.options = spec, simulator_settings(settings), sim, options
        self.record_dir = record_dir
        self.world = World.from_yaml(spec.map_yaml, wall_height_m=sim.world.wall_height_m, robot=settings.robot)
        self._own_dir = options.work_dir is None
        self.dir = Path(tempfile.mkdtemp(prefix="hexplore-realtime-") if self._own_dir else options.work_dir)
        self.dir.mkdir(parents=True, exist_ok=True)
        self.truth_path = self.dir / "truth.json"
        self.proc: subprocess.Popen | None = None
        self.runtime: Runtime | None = None
        self.telemetry = None
        self.needs_link = sim.sensor == "scan2d" or spec.localization == "truth"

    # ------------------------------------------------------------------------------------------------ the run
    def run(self) -> RealtimeResult:
        ep = None
        stderr = open(self.dir / "devices.stderr", "wb")
        try:
            ep = self._open()
            self.proc = self._start_child(ep, stderr)
            warm_s = warm_up(self.spec.explorer, self.settings)        # meanwhile the child gets ready
            # The clock's epoch is provisional until the handshake fixes it, before anything reads the clock.
            clock = ScaledClock(self.options.speed)
            packets, recorder = self._build_run(ep, clock)
            ready_wait_s = self._handshake(ep, clock)
            result = self._loop(ep, clock)
            result.realtime.update(warm_up_s=round(warm_s, 3), ready_wait_s=round(ready_wait_s, 3),
                                   ports=ep.ports(), lidar=dict(packets.stats), rcvbuf_bytes=ep.udp.rcvbuf_bytes,
                                   link=dict(ep.link.stats) if ep.link else None)
            if recorder is not None:
                recorder.close(result)
            return result
        finally:
            if self.telemetry is not None:
                self.telemetry.close()
            self._end_child()
            if ep is not None:
                ep.close()
            stderr.close()
            if self._own_dir:
                shutil.rmtree(self.dir, ignore_errors=True)

    def _open(self) -> _Endpoints:
        udp = UdpSource("127.0.0.1", data_port=0, position_port=None, clock=MonotonicClock())
        try:
            link = LinkReceiver(0) if self.needs_link else None
        except BaseException:
            udp.close()
            raise
        return _Endpoints(udp, link, random_group(), free_udp_port())

    def _build_run(self, ep: _Endpoints, clock: ScaledClock):
        """The same live loops as ``hexplore run`` (runtime/live.py), on the shared sim clock."""
        spec = self.spec
        recorder = Recorder(self.record_dir, spec, self.settings, self.sim) if self.record_dir else None
        if recorder is not None:
            recorder.meta.update(mode="realtime", speed=self.options.speed)
        bus_config = BusConfig(interface="udp_multicast", channel=ep.can_group, port=ep.can_port)

        def bus_factory():
            bus = open_bus(bus_config)
            return bus if recorder is None else RecordingBus(bus, recorder.can_writer, clock, SIM_EPOCH_S)
        packets = ScaledPacketSource(ep.udp, clock, recorder.lidar if recorder else None)
        inputs = {"packets": packets} if self.sim.sensor == "packets" else {"scans": ep.link}
        localization = "odometry" if spec.localization == "odometry" else "external"
        self.live = LiveRun(self.settings, spec.explorer, clock, bus_factory=bus_factory,
                            localization=localization, seed=spec.seed, loop_hz=1.0 / spec.tick_s, **inputs)
        self.runtime = self.live.runtime
        self.live.before_step = truth_feeder(self.runtime, ep.link, self.sim.sensor == "packets")
        if self.settings.telemetry.enabled:          # [telemetry] on: the same publisher as hexplore run's
            from runtime.telemetry import attach
            self.telemetry = attach(self.live, self.settings.telemetry)
        return packets, recorder

    def _handshake(self, ep: _Endpoints, clock: ScaledClock) -> float:
        """Wait for the child's ``ready``, then fix the shared epoch a moment ahead and hand it over."""
        t0 = time.monotonic()
        line = _Lines(self.proc.stdout).wait_for("ready ", self.options.ready_timeout_s)
        if line is None:
            try:            # stdout closed: the child is exiting; give the kernel a moment to report its status
                status = self.proc.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                status = None
            when = (f"exited with status {status} before it was ready" if status is not None
                    else f"not ready within {self.options.ready_timeout_s:.0f} s")
            raise DevicesError(f"devices process {when}: {self._last_words()}")
        ready = json.loads(line)
        if ready.get("lidar_port") != ep.udp.data_port or ready.get("can_port") != ep.can_port:
            raise DevicesError(f"devices process reports other endpoints than it was given: {line}")
        waited = time.monotonic() - t0
        clock.epoch_monotonic_s = time.monotonic() + self.options.start_margin_s
        self.proc.stdin.write(f"{clock.epoch_monotonic_s!r}\n")
        self.proc.stdin.flush()
        clock.sleep(-clock.now())
        return waited

    def _loop(self, ep: _Endpoints, clock: ScaledClock) -> RealtimeResult:
        spec = self.spec
        monitor = _Monitor(spec, self.runtime, self.proc, self.world)
        wall0 = time.monotonic()
        live = self.live.run(until=monitor)
        wall_s, sim_end = time.monotonic() - wall0, clock.now()
        monitor.sample(sim_end)
        if monitor.child_exit is not None:
            raise DevicesError(f"devices process exited with status {monitor.child_exit} at sim {sim_end:.2f} s: "
                               f"{self._last_words()}")
        rc = self._end_child()
        if not self.truth_path.exists():
            raise DevicesError(f"devices process (status {rc}) wrote no truth file: {self._last_words()}")
        result = self._result(read_truth(self.truth_path), monitor, live.keeper, sim_end, wall_s)
        result.realtime.update(devices_pid=self.proc.pid, devices_returncode=rc)
        return result

    def _start_child(self, ep: _Endpoints, stderr) -> subprocess.Popen:
        spec, sim = self.spec, self.sim
        config = self.dir / "devices_config.json"
        config.write_text(json.dumps({"sim": to_dict(sim), "robot": to_dict(self.settings.robot)}))
        cmd = [sys.executable, "-m", "runtime.cli", "sim", "devices", "--map", str(spec.map_yaml),
               "--lidar-port", str(ep.udp.data_port), "--can-group", ep.can_group,
               "--can-port", str(ep.can_port), "--speed", repr(self.options.speed), "--sensor", sim.sensor,
               "--seed", str(spec.seed), "--slip", repr(spec.slip), "--config", str(config),
               "--truth-out", str(self.truth_path), "--tick-s", repr(spec.tick_s),
               "--trajectory-hz", repr(1.0 / spec.trajectory_period_s), "--wait-start"]
        if ep.link is not None:
            cmd += ["--link-port", str(ep.link.port)]
        if spec.localization == "truth":
            cmd.append("--truth-pose")
        env = {k: v for k, v in os.environ.items() if k != "HEXPLORE_DEBUG"}
        # its own session: a Ctrl-C in the terminal reaches us, and we end it (by pid) after the run is saved
        return subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=stderr, text=True,
                                env=env, start_new_session=True)

    def _end_child(self) -> int | None:
        """SIGTERM by pid, SIGKILL if it outlives ``stop_timeout_s``; always reaped. Returns its status."""
        proc = self.proc
        if proc is None:
            return None
        if proc.poll() is None:
            try:
                proc.send_signal(signal.SIGTERM)
                proc.wait(self.options.stop_timeout_s)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        for pipe in (proc.stdin, proc.stdout):
            try:
                if pipe is not None:
                    pipe.close()
            except OSError:
                pass
        return proc.returncode

    def _last_words(self) -> str:
        try:
            lines = (self.dir / "devices.stderr").read_text(errors="replace").strip().splitlines()
        except OSError:
            lines = []
        return " ".join(lines[-1].split()) if lines else "(nothing on stderr)"

    # ------------------------------------------------------------------------------------------------ results
    def _result(self, truth: dict, monitor: _Monitor, keeper: dict, sim_end: float,
                wall_s: float) -> RealtimeResult:
        spec, runtime = self.spec, self.runtime
        traj = clip_trajectory(truth["trajectory"], sim_end)
        cum = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(traj[:, 1:3], axis=0).T))])
        path_at = lambda t: float(np.interp(t, traj[:, 0], cum))   # noqa: E731 - a one-line lookup
        curve = [(path_at(t), cov) for t, cov in monitor.samples]
        reached = next((d for d, cov in curve if cov >= spec.target), None)
        refused = [Collision(*row) for row in truth["refused_moves"] if row[0] <= sim_end]
        self.world.collisions = refused
        self.world.pose = tuple(float(v) for v in traj[-1, 1:])
        stats = truth["stats"]
        busy = sum(v["total_s"] for v in runtime.times.table().values())
        realtime = {"speed": self.options.speed, "sim_s": round(sim_end, 3), "wall_s": round(wall_s, 3),
                    "real_time_factor": round(sim_end / wall_s, 3) if wall_s > 0 else None,
                    "runtime_busy_fraction": round(busy / wall_s, 4) if wall_s > 0 else None,
                    # steps and control cycles per sim second: below 1/tick_s and 1/control_period_s the runtime
                    # did not keep up with the speed (the rate keeper skips slots rather than burst)
                    "runtime_step_hz": round(keeper["frames"] / sim_end, 2) if sim_end > 0 else None,
                    "control_hz": round(runtime.times.calls["control"] / sim_end, 2) if sim_end > 0 else None,
                    "runtime_rate_keeper": keeper,
                    "command_interval_sim_ms": self.live.driver.command_intervals.summary_ms(),
                    "devices": stats}
        return RealtimeResult(spec=spec, world=self.world, runtime=runtime, trajectory=traj, curve=curve,
                              distance_to_target_m=reached, termination=monitor.termination, sim_s=sim_end,
                              wall_s=wall_s, collisions=int(stats["collisions"]),
                              odometry_drift_m=self._drift(traj), stage_times=runtime.times.table(),
                              settings=self.settings, sim=self.sim, realtime=realtime)

    def _drift(self, traj: np.ndarray) -> float:
        """|runtime pose mapped into map - true pose at that pose's stamp|."""
        pose = self.runtime.autonomy.poses.latest
        if pose is None:
            return 0.0
        t = min(max(pose.stamp_s, traj[0, 0]), traj[-1, 0])
        x, y = np.interp(t, traj[:, 0], traj[:, 1]), np.interp(t, traj[:, 0], traj[:, 2])
        in_map = Transform2D(*self.world.start).compose(Transform2D(pose.x_m, pose.y_m, pose.yaw_rad))
        return math.hypot(in_map.x_m - x, in_map.y_m - y)


def clip_trajectory(rows: np.ndarray, t_end: float) -> np.ndarray:
    """Rows up to ``t_end`` and one interpolated row at ``t_end`` (the child ran a moment longer than the run)."""
    rows = np.asarray(rows, dtype=np.float64)
    keep = rows[rows[:, 0] <= t_end]
    if len(keep) == len(rows) or len(keep) == 0 or keep[-1, 0] == t_end:
        return keep if len(keep) else rows[:1]
    yaw = np.unwrap(rows[:, 3])
    last = [t_end] + [float(np.interp(t_end, rows[:, 0], col)) for col in (rows[:, 1], rows[:, 2], yaw)]
    last[3] = math.remainder(last[3], 2.0 * math.pi)
    return np.vstack([keep, last])


def run_realtime(spec: RunSpec, settings: Settings, sim: SimSensorConfig, speed: float = 1.0,
                 record_dir: Path | None = None, options: RealtimeOptions | None = None) -> RealtimeResult:
    """``hexplore sim --mode realtime``: one run across two processes."""
    options = dataclasses.replace(options or RealtimeOptions(), speed=speed)
    return RealtimeSim(spec, settings, sim, options, record_dir).run()
