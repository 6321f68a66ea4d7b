"""``warm_up()``: compile (or load from numba's cache) every kernel of the map stage, the projection's included, on
a tiny scan (call once at start-up: ~0.1 s with a warm cache, ~5 s cold)."""
from __future__ import annotations

import math
import time

import numpy as np

from ..messages import PlanarScan, Pose2D
from .config import MappingConfig
from .pose_buffer import PoseBuffer
from .stage import MapStage


def warm_up() -> float:
    """Compile (or load from cache) every kernel the map stage runs, on a tiny scan; returns seconds taken."""
    t0 = time.perf_counter()
    stage = MapStage(MappingConfig(initial_size_m=4.0))
    n = 16
    angles = np.linspace(-math.pi, math.pi, n, endpoint=False)
    ranges = np.where(np.arange(n) % 2 == 0, 1.0, np.nan)
    scan = PlanarScan(stamp_s=0.05, angles_rad=angles, ranges_m=ranges, no_return=np.isnan(ranges), max_range_m=1.5,
                      t_s=np.full(n, 0.05))
    poses = PoseBuffer()
    for p in (Pose2D(0.0, 0.0, 0.0, 0.0), Pose2D(0.1, 0.01, 0.0, 0.0)):
        poses.add(p)
    stage.step(scan, poses, 0.1)
    stage.step(scan, poses, 0.1)
    pts = np.array([1.0, 0.0, 2.0]), np.array([0.0, 1.0, 0.0]), np.array([0.5, 0.5, 0.05])
    stage.projector.project_points(*pts, np.zeros(3), 0.1, 0.0, 0.1)      # the revolution path's kernel too
    return time.perf_counter() - t0
