"""Lock-step closed loop: the simulated world and devices and the real runtime, on one simulated clock.

Each tick (``tick_s``, 10 ms by default) the simulated base takes the runtime's CAN frames and integrates, the world
refuses a colliding move (the base stops), the simulated lidar emits the packets (or planar scans) that fell due,
and then ``Runtime.step(now)`` runs exactly as on the robot: it sees VLP-16 payloads through a ``QueueSource`` and
CAN frames on a python-can ``virtual`` bus, nothing else. One thread, one seed: a run is deterministic.
"""
from __future__ import annotations

import dataclasses

import json
import math
import subprocess
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import can
import numpy as np

from drivers.vlp16.pcap import PcapWriter
from drivers.vlp16.sources import QueueSource
from runtime.app import Runtime, StageTimes
from runtime.clock import SimClock
from runtime.config import to_dict
from runtime.frames import Transform2D
from runtime.messages import PlanarScan, Pose2D
from runtime.settings import Settings
from runtime.warmup import warm_up

from drivers.sim.harness.recording import RecordingBus
from drivers.sim.harness.outputs import coverage, map_placement
from drivers.sim.scan2d import SimScan2d
from drivers.sim.scout_base import SimBaseConfig, SimulatedScoutBase
from drivers.sim.sim_config import SIM_EPOCH_S, SimSensorConfig
from drivers.sim.vlp16 import SimVlp16
from drivers.sim.world import World



@dataclass(frozen=True)
class RunSpec:
    """One closed-loop run."""
    map_yaml: Path
    explorer: str = "frontier"
    seed: int = 0
    localization: Literal["odometry", "truth"] = "odometry"
    max_distance_m: float = 1500.0
    max_sim_s: float = 7200.0
    target: float = 0.95
    tick_s: float = 0.02                   # the CAN period: one 0x111 slot and one feedback batch per tick
    trajectory_period_s: float = 0.05      # 20 Hz true-pose samples
    coverage_period_s: float = 0.5         # how often coverage is measured (for the curve and distance-to-target)
    slip: float = 0.0


@dataclass
class RunResult:
    spec: RunSpec
    world: World
    runtime: Runtime
    trajectory: np.ndarray                 # (N, 4) t, x, y, yaw in map
    curve: list[tuple[float, float]]       # (path length m, coverage) samples
    distance_to_target_m: float | None
    termination: str
    sim_s: float
    wall_s: float
    collisions: int
    odometry_drift_m: float                # |odom pose mapped into map - true pose| at the end
    stage_times: dict = field(default_factory=dict)
    sim_stage_times: dict = field(default_factory=dict)   # the simulator's own side (base, world, sensor, ...)
    settings: Settings | None = None       # what the run actually used (after making lidar and sim agree)
    sim: SimSensorConfig | None = None


class ScanQueue:
    """The scan2d counterpart of QueueSource: planar scans waiting for the runtime."""

    def __init__(self) -> None:
        self._scans: list[PlanarScan] = []

    def push(self, scans: list[PlanarScan]) -> None:
        self._scans.extend(scans)

    def read(self) -> list[PlanarScan]:
        out, self._scans = self._scans, []
        return out


def simulator_settings(settings: Settings) -> Settings:
    """The simulator has no operator to press start: the supervisor arms and explores at once."""
    return dataclasses.replace(settings, safety=dataclasses.replace(settings.safety, autostart=True))


class LockstepSim:
    def __init__(self, spec: RunSpec, settings: Settings, sim: SimSensorConfig,
                 record_dir: Path | None = None) -> None:
        settings = simulator_settings(settings)
        self.spec, self.settings, self.sim = spec, settings, sim
        self.warm_up_s = warm_up(spec.explorer, settings)     # before the clock starts: no JIT in decision times
        self.world = World.from_yaml(spec.map_yaml, wall_height_m=sim.world.wall_height_m, robot=settings.robot)
        self.clock = SimClock(0.0)
        rng = np.random.default_rng(spec.seed)
        channel = f"hexplore-sim-{uuid.uuid4().hex}"
        self.base_bus = can.Bus(interface="virtual", channel=channel)
        runtime_bus = can.Bus(interface="virtual", channel=channel)
        self.base = SimulatedScoutBase(self.base_bus, SimBaseConfig(slip=spec.slip,
                                                                    contact_odometry=sim.world.contact_odometry))
        self.base.set_pose(*self.world.start)
        self.recorder = Recorder(record_dir, spec, settings, sim) if record_dir is not None else None
        if self.recorder is not None:
            runtime_bus = RecordingBus(runtime_bus, self.recorder.can_writer, self.clock, SIM_EPOCH_S)
        self.runtime_bus = runtime_bus
        if sim.sensor == "packets":
            self.lidar = SimVlp16.from_world(self.world, sim, rng, epoch_s=SIM_EPOCH_S)
            self.lidar.warm_up()
            self.queue = QueueSource(max_packets=1_000_000)
            inputs = {"packets": self.queue}
        else:
            self.lidar = SimScan2d.from_world(self.world, sim, rng)
            self.queue = ScanQueue()
            inputs = {"scans": self.queue}
        localization = "odometry" if spec.localization == "odometry" else "external"
        self.runtime = Runtime(settings, runtime_bus, spec.explorer, localization=localization, seed=spec.seed,
                               **inputs)
        self._start = Transform2D(*self.world.start)
        self._placement = map_placement(self.world.start, self.world.truth)
        self._odom_of_map = self._start.inverse()

    # ------------------------------------------------------------------ the loop
    def run(self) -> RunResult:
        spec = self.spec
        clock = time.perf_counter            # profiling and wall_s only: the loop runs on the simulated clock
        times = StageTimes()
        wall0 = clock()
        traj, curve = [], []
        next_traj, next_cov = 0.0, 0.0
        reached_at: float | None = None
        path_m, last_xy = 0.0, self.world.start[:2]
        contact, collisions = False, 0
        termination = "budget"
        truth_free = self.world.truth.tri == 254
        while True:
            t = self.clock.now()
            if t >= next_traj - 1e-9:
                traj.append((t, *self.world.pose))
                next_traj += spec.trajectory_period_s
            if t >= next_cov - 1e-9:
                t0 = clock()
                cov = self._coverage(truth_free)
                times.add("sim.coverage", clock() - t0)
                curve.append((path_m, cov))
                if reached_at is None and cov >= spec.target:
                    reached_at = path_m
                next_cov += spec.coverage_period_s
            if self.runtime.done is not None:
                termination = self.runtime.done.reason
                break
            if path_m >= spec.max_distance_m or t >= spec.max_sim_s:
                break
            t = self.clock.advance(spec.tick_s)
            t0 = clock()
            hit = self._move_base(t)
            t1 = clock()
            collisions += hit and not contact
            contact = hit
            x, y = self.world.pose[:2]
            path_m += math.hypot(x - last_xy[0], y - last_xy[1])
            last_xy = (x, y)
            self._sense(t)
            t2 = clock()
            self.runtime.step(t)
            times.add("sim.base_and_world", t1 - t0)
            times.add("sim.sensor", t2 - t1)
            times.add("runtime", clock() - t2)
        traj.append((self.clock.now(), *self.world.pose))
        curve.append((path_m, self._coverage(truth_free)))
        if reached_at is None and curve[-1][1] >= spec.target:
            reached_at = path_m
        self.runtime.shutdown(self.clock.now())
        result = RunResult(spec=spec, world=self.world, runtime=self.runtime, trajectory=np.array(traj),
                           curve=curve, distance_to_target_m=reached_at, termination=termination,
                           sim_s=self.clock.now(), wall_s=clock() - wall0, collisions=collisions,
                           odometry_drift_m=self._drift(), stage_times=self.runtime.times.table(),
                           sim_stage_times=times.table(), settings=self.settings, sim=self.sim)
        if self.recorder is not None:
            self.recorder.close(result)
        self.base_bus.shutdown()
        self.runtime_bus.shutdown()
        return result

    def _move_base(self, t: float) -> bool:
        """Step the base; True when the world refused the move (contact)."""
        self.base.step(self.spec.tick_s, t)
        if self.world.try_move(t, *self.base.pose):
            return False
        self.base.refuse_move(*self.world.pose)
        return True

    def _sense(self, t: float) -> None:
        history = self.world.history
        if isinstance(self.lidar, SimVlp16):
            batch = self.lidar.packets_until(t, history)
            push, recorder = self.queue.push, self.recorder
            for payload, stamp in zip(batch.payloads(), batch.send_s.tolist()):
                push(payload, stamp)
                if recorder is not None:
                    recorder.lidar(payload, stamp)
        else:
            self.queue.push(self.lidar.scans_until(t, history))
        if self.spec.localization == "truth":
            odom = self._odom_of_map.compose(Transform2D(*self.world.pose))
            self.runtime.add_pose(Pose2D(t, odom.x_m, odom.y_m, odom.yaw_rad))

    def _coverage(self, truth_free: np.ndarray) -> float:
        snap = self.runtime.autonomy.snapshot
        if snap is None:
            return 0.0
        return coverage(self._placement.place(snap.tri, snap.geometry), truth_free)

    def final_map(self):
        """(tri, geometry) of the runtime's grid now."""
        grid = self.runtime.autonomy.map.grid
        return grid.tri.copy(), grid.geometry

    def _drift(self) -> float:
        pose = self.runtime.autonomy.poses.latest
        if pose is None:
            return 0.0
        in_map = self._start.compose(Transform2D(pose.x_m, pose.y_m, pose.yaw_rad))
        return math.hypot(in_map.x_m - self.world.pose[0], in_map.y_m - self.world.pose[1])


class Recorder:
    """``--record DIR``: lidar.pcap (as the sensor would send it), can.log (candump, R/T, the runtime's view of
    the bus) and meta.json, all on one clock: sim epoch + t."""

    def __init__(self, out_dir: Path, spec: RunSpec, settings: Settings, sim: SimSensorConfig) -> None:
        out_dir.mkdir(parents=True, exist_ok=True)
        self.dir = out_dir
        self.pcap = PcapWriter(out_dir / "lidar.pcap", src=("192.168.1.201", 2368), dst=("255.255.255.255", 2368))
        self.can_writer = can.CanutilsLogWriter(str(out_dir / "can.log"), channel="can0")
        self.meta = {"map": str(spec.map_yaml), "explorer": spec.explorer, "seed": spec.seed,
                     "localization": spec.localization, "sensor": sim.sensor, "epoch_s": SIM_EPOCH_S,
                     "config": {"runtime": to_dict(settings), "sim": to_dict(sim)}, "commit": _commit()}

    def lidar(self, payload: bytes, stamp_s: float) -> None:
        self.pcap.write(payload, SIM_EPOCH_S + stamp_s)

    def close(self, result: RunResult) -> None:
        self.pcap.close()
        self.can_writer.stop()
        self.meta.update(sim_s=round(result.sim_s, 3), termination=result.termination,
                         lidar_packets=self.pcap.records)
        (self.dir / "meta.json").write_text(json.dumps(self.meta, indent=1) + "\n")


def _commit() -> str | None:
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5,
                             cwd=Path(__file__).resolve().parent)
        return out.stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        return None
