"""Timing helpers for ``hexplore bench latency``: ``dwa_ms``, one controller cycle.

``bench_dwa(snapshot, reps)`` plans the across-the-scene path (planning.bench) and times ``DwaController.step``
at poses spread along it, heading along the path at 0.6 m/s, so the cycles include open space, corridors and
corners (the footprint check's slow case is near walls). ``warm_up()`` compiles the footprint kernels. The clock
here is ``time.perf_counter``: this is the bench layer, not a stage.
"""
from __future__ import annotations

import math
import time

import numpy as np

from runtime.mapping.snapshot import MapSnapshot
from runtime.messages import Path, Pose2D
from runtime.robot import RobotGeometry
from runtime.control.config import ControllerConfig
from runtime.control.controller import DwaController
from runtime.control.footprint import warm_up
from runtime.control.local_path import resample

BENCH_SPEED_MPS = 0.6


def bench_poses(path: Path, n: int) -> list[Pose2D]:
    """``n`` poses evenly spread along the path, each facing along it."""
    dense = resample(path.xy_m, 0.05)
    if len(dense) < 2:
        raise ValueError("bench path is a single point")
    idx = np.linspace(0, len(dense) - 2, n).round().astype(int)
    d = dense[idx + 1] - dense[idx]
    return [Pose2D(0.0, float(dense[i, 0]), float(dense[i, 1]), math.atan2(dy, dx)) for i, (dx, dy) in zip(idx, d)]


def bench_dwa(snapshot: MapSnapshot, reps: int = 200, path: Path | None = None,
              config: ControllerConfig | None = None, robot: RobotGeometry | None = None) -> list[float]:
    """Milliseconds per controller cycle, ``reps`` of them at poses along ``path`` (default: across the scene)."""
    from runtime.bench.planning import across_scene_query
    from runtime.planning import plan, warm_up as planning_warm_up
    warm_up()
    if path is None:
        planning_warm_up()
        path = plan(snapshot, *across_scene_query(snapshot))
    controller = DwaController(robot or RobotGeometry(), config or ControllerConfig())
    poses = bench_poses(path, min(reps, 50))
    controller.step(snapshot, poses[0], (BENCH_SPEED_MPS, 0.0), path, 0.0)     # untimed first cycle
    out = []
    for i in range(reps):
        pose = poses[i % len(poses)]
        t0 = time.perf_counter()
        controller.step(snapshot, pose, (BENCH_SPEED_MPS, 0.0), path, 0.05 * i)
        out.append((time.perf_counter() - t0) * 1e3)
    return out
