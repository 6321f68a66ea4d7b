"""Timing helpers for ``hexplore bench latency``: ``astar_ms``.

``across_scene_query(snapshot)`` picks the longest query the map allows: from the robot to the reachable cell with
the largest path distance (``reach_m``), i.e. "across the scene". ``bench_astar(snapshot, reps)`` times
``AStarPlanner.plan`` on it (buffers reused, as the app does), after ``warm_up()``. The clock here is
``time.perf_counter``: this is the bench layer, not a stage.
"""
from __future__ import annotations

import time

import numpy as np

from runtime.mapping.snapshot import MapSnapshot
from runtime.planning.astar import AStarPlanner, warm_up
from runtime.planning.config import PlannerConfig


def across_scene_query(snapshot: MapSnapshot) -> tuple[tuple[float, float], tuple[float, float]]:
    """(start_xy, goal_xy): the robot and the reachable cell farthest from it by path."""
    reach = np.where(np.isfinite(snapshot.reach_m), snapshot.reach_m, -1.0)
    iy, ix = np.unravel_index(int(np.argmax(reach)), reach.shape)
    if reach[iy, ix] <= 0.0:
        raise ValueError("the snapshot has no reachable cell besides the robot's: nothing to plan across")
    return snapshot.robot_xy_m, snapshot.geometry.xy_of(int(iy), int(ix))


def bench_astar(snapshot: MapSnapshot, reps: int = 200, config: PlannerConfig | None = None) -> list[float]:
    """Milliseconds per across-the-scene query, ``reps`` of them (each must find its path)."""
    warm_up()
    planner = AStarPlanner(config or PlannerConfig())
    start, goal = across_scene_query(snapshot)
    planner.plan(snapshot, start, goal)          # first touch of the buffers, untimed
    out = []
    for _ in range(reps):
        t0 = time.perf_counter()
        planner.plan(snapshot, start, goal)
        out.append((time.perf_counter() - t0) * 1e3)
    return out
