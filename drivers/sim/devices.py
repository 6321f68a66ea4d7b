"""The simulated devices as a process of their own (``hexplore sim devices``): the realtime mode's far end, and a
stand-in robot a developer can point a runtime at.

It owns the world (ground-truth map, true pose, collisions), the simulated Scout-Mini base on ``udp_multicast``
CAN (``hop_limit`` 0, its own group and port) and the simulated lidar: real 1206-byte VLP-16 packets sent over UDP
to ``127.0.0.1:<lidar port>``, or, with ``--sensor scan2d``, planar scans over the loopback link of
``scan_link.py``. Everything is paced on a ``ScaledClock`` (``--speed N``: N sim seconds per wall second); each
tick the base takes the runtime's frames and integrates, the world refuses a colliding move (the base stops), and
the lidar sends what fell due, as in the lock-step loop.

Life cycle: it prints ``ready {json}`` once its sockets are open and its kernels compiled; with ``--wait-start``
it then reads the sim epoch (a CLOCK_MONOTONIC time, or ``now``) from stdin, so that the runtime that started it
shares its clock, and it stops when stdin closes (the parent is gone). ``started {json}`` gives the epoch. It stops on SIGTERM/SIGINT, on
``--stop-file`` appearing or at ``--max-sim-s``; it then writes the truth file (``--truth-out``: true trajectory
``t,x,y,yaw`` in ``map`` at ``--trajectory-hz``, collisions, stats), prints ``stopped {stats}`` and exits 0.
"""
from __future__ import annotations

import argparse
import json
import logging
import math
import os
import signal
import socket
import sys
import threading
import time
from collections import Counter
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from drivers.scout.bus import BUS_ERRORS, open_bus
from drivers.scout.config import DEFAULT_UDP_GROUP, DEFAULT_UDP_PORT, BusConfig
from runtime.clock import RateKeeper, ScaledClock
from runtime.config import ConfigError, from_dict, read_toml
from runtime.frames import Transform2D
from runtime.messages import PlanarScan, Pose2D
from runtime.robot import RobotGeometry

from .scan2d import SimScan2d
from .scan_link import LinkSender
from .scout_base import SimBaseConfig, SimulatedScoutBase
from .sim_config import SIM_EPOCH_S, SimSensorConfig
from .vlp16 import SimVlp16
from .world import World

LOOPBACK = "127.0.0.1"
MAX_COLLISIONS_KEPT = 10_000      # refused moves listed in the truth file; the count is always complete


@dataclass(frozen=True)
class DevicesOptions:
    map_yaml: Path
    lidar_port: int = 2368             # VLP-16 data packets to 127.0.0.1:lidar_port
    link_port: int = 2370              # scan2d scans and truth poses to 127.0.0.1:link_port
    can_group: str = DEFAULT_UDP_GROUP
    can_port: int = DEFAULT_UDP_PORT
    speed: float = 1.0
    seed: int = 0
    slip: float = 0.0
    tick_s: float = 0.01               # sim seconds per device step (collision checks happen at this step)
    trajectory_period_s: float = 0.05  # true-pose samples in the truth file (20 Hz)
    truth_pose: bool = False           # also send the true pose in odom on the link (--localization truth)
    max_sim_s: float | None = None

    def __post_init__(self) -> None:
        for name in ("speed", "tick_s", "trajectory_period_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0 (got {getattr(self, name)})")
        for name in ("lidar_port", "link_port", "can_port"):
            if not 0 < getattr(self, name) < 65536:
                raise ValueError(f"{name} out of range ({getattr(self, name)})")
        if self.max_sim_s is not None and not self.max_sim_s > 0:
            raise ValueError(f"max_sim_s must be > 0 (got {self.max_sim_s})")


@dataclass
class DeviceOutput:
    payloads: list[bytes]              # VLP-16 packets due now
    scans: list[PlanarScan]            # or planar scans (scan2d)
    hit: bool                          # the world refused this step's move


class SimDevices:
    """The devices' stage: no sockets or clock of its own (the base's python-can bus is handed in). ``step(t)``
    advances everything from the last step to sim time ``t`` and returns what the sensor sends."""

    def __init__(self, world: World, base: SimulatedScoutBase, sim: SimSensorConfig, rng: np.random.Generator,
                 trajectory_period_s: float = 0.05) -> None:
        self.world, self.base = world, base
        self.base.set_pose(*world.start)
        if sim.sensor == "packets":
            self.lidar: SimVlp16 | SimScan2d = SimVlp16.from_world(world, sim, rng, epoch_s=SIM_EPOCH_S)
            self.lidar.warm_up()
        else:
            self.lidar = SimScan2d.from_world(world, sim, rng)
            # compile (or load) the caster and the range model now, on a throwaway generator: the seeded one
            # must start the run untouched
            world.caster.distances(world.start[0], world.start[1], np.zeros(1), 1.0)
            sim.range.measure(np.ones(1), np.random.default_rng(0))
        self.t = 0.0
        self.trajectory: list[tuple[float, float, float, float]] = [(0.0, *world.start)]
        self.collisions = 0               # contact onsets, as the lock-step loop counts them
        self._period = trajectory_period_s
        self._next_sample = trajectory_period_s
        self._contact = False
        self._odom_of_map = Transform2D(*world.start).inverse()

    def step(self, t: float) -> DeviceOutput:
        dt = t - self.t
        if dt <= 0:
            return DeviceOutput([], [], self._contact)
        self.base.step(dt, t)
        hit = not self.world.try_move(t, *self.base.pose)
        if hit:                                          # the base stops where the world left it
            self.base.refuse_move(*self.world.pose)
        self.collisions += hit and not self._contact
        self._contact = hit
        self.t = t
        if t >= self._next_sample - 1e-9:
            self.trajectory.append((t, *self.world.pose))
            self._next_sample = max(self._next_sample + self._period, t)
        if isinstance(self.lidar, SimVlp16):
            return DeviceOutput(self.lidar.packets_until(t, self.world.history).payloads(), [], hit)
        return DeviceOutput([], self.lidar.scans_until(t, self.world.history), hit)

    def odom_pose(self) -> Pose2D:
        """The true pose in ``odom`` (origin at the start pose), as ``--localization truth`` feeds it."""
        p = self._odom_of_map.compose(Transform2D(*self.world.pose))
        return Pose2D(self.t, p.x_m, p.y_m, p.yaw_rad)


class DevicesProcess:
    """The app around ``SimDevices``: sockets, the scaled clock, the paced loop and the stop conditions."""

    def __init__(self, options: DevicesOptions, sim: SimSensorConfig, robot: RobotGeometry | None = None) -> None:
        self.options, self.sim = options, sim
        self.world = World.from_yaml(options.map_yaml, wall_height_m=sim.world.wall_height_m, robot=robot)
        self.stop = threading.Event()
        self.stats: Counter[str] = Counter()
        self.bus = open_bus(BusConfig(interface="udp_multicast", channel=options.can_group, port=options.can_port))
        self.lidar_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.link = LinkSender(options.link_port) if (sim.sensor == "scan2d" or options.truth_pose) else None
        base = SimulatedScoutBase(self.bus, SimBaseConfig(slip=options.slip,
                                                          contact_odometry=sim.world.contact_odometry))
        self.devices = SimDevices(self.world, base, sim, np.random.default_rng(options.seed),
                                  options.trajectory_period_s)
        self.keeper: RateKeeper | None = None
        self.wall_s = 0.0
        self.busy_s = 0.0

    def ready_info(self) -> dict:
        o = self.options
        return {"pid": os.getpid(), "map": str(o.map_yaml), "sensor": self.sim.sensor, "speed": o.speed,
                "lidar_port": o.lidar_port, "link_port": o.link_port if self.link else None,
                "can_group": o.can_group, "can_port": o.can_port, "start": list(self.world.start)}

    def run(self, epoch_monotonic_s: float, stop_file: Path | None = None) -> None:
        """Pace the devices from sim time 0 (at ``epoch_monotonic_s``) until told to stop."""
        o = self.options
        clock = ScaledClock(o.speed, epoch_monotonic_s)
        clock.sleep(-clock.now())                    # the epoch may lie a moment ahead
        self.keeper = keeper = RateKeeper(1.0 / o.tick_s, clock)
        wall0 = time.monotonic()
        next_file_check = wall0
        while not self.stop.is_set():
            t0 = time.perf_counter()
            now = clock.now()
            self._emit(self.devices.step(now))
            self.busy_s += time.perf_counter() - t0
            if o.max_sim_s is not None and now >= o.max_sim_s:
                break
            if stop_file is not None and time.monotonic() >= next_file_check:
                next_file_check += 0.1
                if stop_file.exists():
                    break
            keeper.keep_time()
        self.wall_s = time.monotonic() - wall0

    def _emit(self, out: DeviceOutput) -> None:
        address = (LOOPBACK, self.options.lidar_port)
        for payload in out.payloads:
            try:
                self.lidar_sock.sendto(payload, address)
                self.stats["packets_sent"] += 1
            except ConnectionRefusedError:          # nobody listening (yet / any more): a sensor does not care
                self.stats["packets_refused"] += 1
            except OSError as exc:
                self.stats[f"packets_send_error_{exc.errno}"] += 1
        if self.link is not None:
            for scan in out.scans:
                self.link.send_scan(scan)
            if self.options.truth_pose:
                self.link.send_pose(self.devices.odom_pose())

    def summary(self) -> dict:
        d, base, k = self.devices, self.devices.base, self.keeper
        ks = k.stats if k is not None else None
        return {
            "sim_s": round(d.t, 4), "wall_s": round(self.wall_s, 4),
            "real_time_factor": round(d.t / self.wall_s, 3) if self.wall_s > 0 else None,
            "busy_fraction": round(self.busy_s / self.wall_s, 4) if self.wall_s > 0 else None,
            "ticks": ks.frames if ks else 0,
            "tick_hz": round(ks.frames / d.t, 2) if ks and d.t > 0 else None,     # per sim second
            "rate_keeper": _keeper_stats(k),
            "collisions": d.collisions, "refused_moves": len(self.world.collisions),
            "base": {"commands_received": base.commands_received, "timeouts": base.timeouts, "mode": base.mode,
                     "distance_m": round(base.distance_m, 4)},
            "send": dict(self.stats), "link": dict(self.link.stats) if self.link else None,
        }

    def truth(self) -> dict:
        d = self.devices
        final = [(d.t, *self.world.pose)] if d.t > d.trajectory[-1][0] else []
        rows = np.round(np.array(d.trajectory + final, dtype=np.float64), 6)
        collisions = [[c.t_s, c.x_m, c.y_m, c.yaw_rad] for c in self.world.collisions[:MAX_COLLISIONS_KEPT]]
        return {"map": str(self.options.map_yaml), "start": list(self.world.start), "sensor": self.sim.sensor,
                "speed": self.options.speed, "seed": self.options.seed, "columns": ["t", "x", "y", "yaw"],
                "trajectory": rows.tolist(), "refused_moves": collisions, "stats": self.summary()}

    def close(self) -> None:
        self.lidar_sock.close()
        if self.link is not None:
            self.link.close()
        self.bus.shutdown()


def _keeper_stats(keeper: RateKeeper | None) -> dict | None:
    """A rate keeper's lag statistics, in sim seconds of its clock."""
    if keeper is None:
        return None
    s = keeper.stats
    return {"rate_hz": round(1.0 / keeper.period_s, 3), "frames": s.frames, "lagged_frames": s.lagged_frames,
            "overruns": s.overruns, "max_lag_s": round(s.max_lag_s, 6),
            "mean_lag_s": round(s.total_lag_s / s.lagged_frames, 6) if s.lagged_frames else 0.0}


def write_truth(path: Path, truth: dict) -> None:
    """Atomically (write + rename), so a reader never sees half a file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(truth) + "\n")
    os.replace(tmp, path)


def read_truth(path: Path) -> dict:
    """The truth file back, trajectory as an (N, 4) array."""
    truth = json.loads(Path(path).read_text())
    truth["trajectory"] = np.asarray(truth["trajectory"], dtype=np.float64).reshape(-1, 4)
    return truth


def load_devices_config(path: Path | None, sensor: str | None) -> tuple[SimSensorConfig, RobotGeometry]:
    """The ``[sim]`` and ``[robot]`` tables of a TOML (configs/sim.toml style) or JSON file; other tables are the
    runtime's and ignored here. ``sensor`` overrides ``sim.sensor``."""
    data: dict = {}
    if path is not None:
        if path.suffix == ".json":
            try:
                data = json.loads(path.read_text(), parse_constant=_no_constant)
            except (OSError, ValueError) as exc:
                raise ConfigError(f"{path}: cannot read JSON ({exc})") from None
        else:
            data = read_toml(path)
    sim = from_dict(SimSensorConfig, data.get("sim", {}), "sim")
    robot = from_dict(RobotGeometry, data.get("robot", {}), "robot")
    return (replace(sim, sensor=sensor) if sensor else sim), robot


def _no_constant(name: str):
    raise ValueError(f"{name} is not a setting")


# ---------------------------------------------------------------------------------------------------- the CLI
def add_devices_arguments(p: argparse.ArgumentParser) -> None:
    """``hexplore sim devices``'s options (``commands.py`` mounts them). Non-numbers, NaN and inf are refused by
    argparse (exit 2); ranges and ports by ``DevicesOptions`` (one line, exit 1)."""
    from runtime.cli import finite_float
    from runtime.cli import seed as seed_type
    p.add_argument("--map", type=Path, required=True, metavar="MAP.yaml", help="ground-truth map with a start pose")
    p.add_argument("--lidar-port", type=int, default=2368, metavar="P", help="VLP-16 packets to 127.0.0.1:P")
    p.add_argument("--link-port", type=int, default=2370, metavar="P",
                   help="scan2d scans (and --truth-pose poses) to 127.0.0.1:P")
    p.add_argument("--can-group", default=DEFAULT_UDP_GROUP, help="udp_multicast CAN group (hop_limit 0)")
    p.add_argument("--can-port", type=int, default=DEFAULT_UDP_PORT, metavar="Q", help="udp_multicast CAN port")
    p.add_argument("--speed", type=finite_float, default=1.0, metavar="N", help="sim seconds per wall second")
    p.add_argument("--sensor", choices=("packets", "scan2d"), default=None, help="default: the config's, packets")
    p.add_argument("--seed", type=seed_type, default=0, help="noise seed, 0 .. 2^32-1 (default 0)")
    p.add_argument("--slip", type=finite_float, default=0.0, help="wheel scrub of the simulated base (0 = none)")
    p.add_argument("--config", type=Path, metavar="FILE", help="TOML or JSON with [sim] and [robot] tables")
    p.add_argument("--truth-out", type=Path, metavar="FILE", help="write the truth file here when stopped")
    p.add_argument("--stop-file", type=Path, metavar="FILE", help="stop when this file appears")
    p.add_argument("--truth-pose", action="store_true", help="also send the true pose on the link")
    p.add_argument("--wait-start", action="store_true",
                   help="after 'ready', read the sim epoch (CLOCK_MONOTONIC s or 'now') from stdin; stop at EOF")
    p.add_argument("--tick-s", type=finite_float, default=0.01, help="sim seconds per device step")
    p.add_argument("--trajectory-hz", type=finite_float, default=20.0, help="truth samples per sim second (>= 10)")
    p.add_argument("--max-sim-s", type=finite_float, default=None, metavar="S", help="stop at this sim time")


def run_devices(args: argparse.Namespace) -> int:
    from runtime.cli import CliError
    from runtime.mapping.mapio import MapFileError

    if args.trajectory_hz < 10:
        raise CliError("--trajectory-hz must be >= 10")
    try:
        options = DevicesOptions(
            map_yaml=args.map, lidar_port=args.lidar_port, link_port=args.link_port, can_group=args.can_group,
            can_port=args.can_port, speed=args.speed, seed=args.seed, slip=args.slip, tick_s=args.tick_s,
            trajectory_period_s=1.0 / args.trajectory_hz, truth_pose=args.truth_pose, max_sim_s=args.max_sim_s)
        sim, robot = load_devices_config(args.config, args.sensor)
        _check_start(args.map)
        process = DevicesProcess(options, sim, robot)
    except (ValueError, MapFileError) as exc:        # ConfigError is a ValueError
        raise CliError(" ".join(str(exc).split())) from None
    except BUS_ERRORS as exc:                        # a socket that cannot be opened: the port, the group
        # the half-built bus would say "not properly shut down" when collected: a second line, and no news
        logging.getLogger("can").setLevel(logging.CRITICAL)
        raise CliError(f"cannot open the devices' sockets (lidar to 127.0.0.1:{args.lidar_port}, CAN "
                       f"{args.can_group}:{args.can_port}): {getattr(exc, 'strerror', None) or exc}") from None
    try:
        return _serve(process, args)
    finally:
        process.close()


def _check_start(map_yaml: Path) -> None:
    """The map's start pose must lie inside the map, on a free cell (runtime.mapping.mapio.check_start)."""
    from runtime.mapping.mapio import check_start, load_map
    m = load_map(map_yaml)
    if m.start is None:
        raise ValueError(f"{map_yaml}: no start pose (add 'start: [x, y, theta]' to the YAML)")
    check_start(m, map_yaml)


def _serve(process: DevicesProcess, args: argparse.Namespace) -> int:
    stop = process.stop
    previous = {sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGTERM, signal.SIGINT)}
    try:
        print("ready " + json.dumps(process.ready_info()), flush=True)
        epoch = time.monotonic()
        if args.wait_start:
            line = sys.stdin.readline().strip()
            if not line:                                 # the parent went away before starting us
                return 1
            epoch = _epoch(line)
            threading.Thread(target=_stop_at_eof, args=(stop,), daemon=True, name="stdin-eof").start()
        # a runtime started by hand shares the sim clock through this: ScaledClock(speed, epoch_monotonic_s)
        print("started " + json.dumps({"epoch_monotonic_s": epoch, "speed": process.options.speed}), flush=True)
        process.run(epoch, args.stop_file)
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    if args.truth_out is not None:
        write_truth(args.truth_out, process.truth())
    print("stopped " + json.dumps(process.summary()), flush=True)
    return 0


def _epoch(line: str) -> float:
    from runtime.cli import CliError
    if line == "now":
        return time.monotonic()
    try:
        epoch = float(line)
    except ValueError:
        epoch = math.nan
    if not math.isfinite(epoch):
        raise CliError(f"--wait-start: expected a CLOCK_MONOTONIC time or 'now' on stdin, got {line[:40]!r}")
    return epoch


def _stop_at_eof(stop: threading.Event) -> None:
    """The parent holds our stdin open; EOF means it is gone, so no orphan outlives it."""
    try:
        while sys.stdin.readline():
            pass
    except (OSError, ValueError):
        pass
    stop.set()
