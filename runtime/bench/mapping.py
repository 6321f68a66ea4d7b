"""Timing and information-gain helpers for ``hexplore bench latency``.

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

from runtime.messages import PlanarScan, Pose2D, Revolution
from runtime.robot import RobotGeometry
from runtime.mapping.config import MappingConfig
from runtime.mapping.pose_buffer import PoseBuffer
from runtime.mapping.snapshot import GridGeometry
from runtime.mapping.stage import MapStage
from runtime.mapping.warm import warm_up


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
