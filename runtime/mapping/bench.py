"""Timing and information-gain helpers for ``hexplore bench latency`` (the lead's command and committed scene).

- ``warm_up()``: JIT-compiles every numba kernel of the map stage (the projection's included) (call once at start-up; with ``cache=True`` a
  warm cache makes it ~0.1 s, a cold one ~5 s).
- ``bench_map_update(scene, reps)``: ms per ``MapStage.step`` (one revolution: projection, pose lookup, ray update,
  entropy, inflation, reachability, and the snapshot copies), after integrating ``scene.prefill`` scans untimed.
- ``information_gain(scans, odometry)``: full vs semi mapping along the same trajectory, known cells per metre.

The clock here is ``time.perf_counter``: this is the app/bench layer, not a stage.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from typing import Sequence

import numpy as np

from ..messages import PlanarScan, Pose2D, Revolution
from ..robot import RobotGeometry
from .config import MappingConfig
from .pose_buffer import PoseBuffer
from .snapshot import GridGeometry
from .stage import MapStage


@dataclass(frozen=True)
class MapBenchScene:
    scans: Sequence[Revolution | PlanarScan]   # in time order
    odometry: Sequence[Pose2D]                 # in time order, covering every scan's time span
    geometry: GridGeometry | None = None       # the grid's initial extent (None: the config's default square)
    prefill: int = 0                           # scans integrated untimed before timing (the "half explored" state)


def full_pose_buffer(odometry: Sequence[Pose2D]) -> PoseBuffer:
    """Every pose of a recorded trajectory (so any scan of it can be placed, in any order)."""
    buf = PoseBuffer(horizon_s=math.inf, max_len=max(len(odometry), 2))
    for p in odometry:
        buf.add(p)
    return buf


def warm_up() -> float:
    """Compile (or load from cache) every kernel the map stage runs, on a tiny scan; returns seconds taken."""
    t0 = time.perf_counter()
    stage = MapStage(MappingConfig(initial_size_m=4.0))
    n = 16
    angles = np.linspace(-math.pi, math.pi, n, endpoint=False)
    ranges = np.where(np.arange(n) % 2 == 0, 1.0, np.nan)
    scan = PlanarScan(stamp_s=0.05, angles_rad=angles, ranges_m=ranges, no_return=np.isnan(ranges), max_range_m=1.5,
                      t_s=np.full(n, 0.05))
    poses = full_pose_buffer([Pose2D(0.0, 0.0, 0.0, 0.0), Pose2D(0.1, 0.01, 0.0, 0.0)])
    stage.step(scan, poses, 0.1)
    stage.step(scan, poses, 0.1)
    pts = np.array([1.0, 0.0, 2.0]), np.array([0.0, 1.0, 0.0]), np.array([0.5, 0.5, 0.05])
    stage.projector.project_points(*pts, np.zeros(3), 0.1, 0.0, 0.1)      # the revolution path's kernel too
    return time.perf_counter() - t0


def bench_map_update(scene: MapBenchScene, reps: int = 200, config: MappingConfig | None = None,
                     robot: RobotGeometry | None = None) -> list[float]:
    """Milliseconds per map update, ``reps`` of them, cycling over the scans after ``scene.prefill``."""
    if len(scene.scans) <= scene.prefill:
        raise ValueError(f"scene has {len(scene.scans)} scans, none after prefill={scene.prefill}")
    warm_up()
    stage = MapStage(config, robot, geometry=scene.geometry)
    poses = full_pose_buffer(scene.odometry)
    for scan in scene.scans[:scene.prefill]:
        stage.step(scan, poses, scan.stamp_s)
    timed = scene.scans[scene.prefill:]
    out = []
    for i in range(reps):
        scan = timed[i % len(timed)]
        t0 = time.perf_counter()
        update = stage.step(scan, poses, scan.stamp_s)
        out.append((time.perf_counter() - t0) * 1e3)
        if update.skipped:
            raise ValueError(f"bench scan {scene.prefill + i % len(timed)} was skipped: {update.skipped}")
    return out


def path_length_m(poses: PoseBuffer, odometry: Sequence[Pose2D], t0: float, t1: float) -> float:
    """Distance travelled between t0 and t1 (interpolated at both ends)."""
    inner = [p.stamp_s for p in odometry if t0 < p.stamp_s < t1]
    xs, ys, _ = poses.at_many(np.array([t0, *inner, t1], dtype=np.float64))
    return float(np.hypot(np.diff(xs), np.diff(ys)).sum())


def information_gain(scans: Sequence[Revolution | PlanarScan], odometry: Sequence[Pose2D],
                     config: MappingConfig | None = None, geometry: GridGeometry | None = None) -> dict:
    """Known cells (FREE + OCCUPIED) and entropy drop per metre travelled, full vs semi mapping, same input."""
    config = config or MappingConfig()
    poses = full_pose_buffer(odometry)
    out: dict = {}
    for mode in ("full", "semi"):
        stage = MapStage(replace(config, mode=mode), geometry=geometry, make_snapshots=False)
        drop = 0.0
        for scan in scans:
            update = stage.step(scan, poses, scan.stamp_s)
            if update.stats is not None:
                drop -= update.stats.delta_entropy_bits
        out[f"{mode}_known_cells"] = stage.grid.known_cells
        out[f"{mode}_entropy_drop_bits"] = drop
        out[f"{mode}_skipped"] = sum(stage.skipped.values())
    start = scans[0].start_s if scans and isinstance(scans[0], Revolution) else (scans[0].stamp_s if scans else 0)
    path = path_length_m(poses, odometry, start, scans[-1].stamp_s) if scans else 0.0
    out["path_m"] = path
    for mode in ("full", "semi"):
        out[f"{mode}_known_cells_per_m"] = out[f"{mode}_known_cells"] / path if path > 0 else math.nan
    semi = out["semi_known_cells"]
    out["full_over_semi"] = out["full_known_cells"] / semi if semi else math.inf
    return out
