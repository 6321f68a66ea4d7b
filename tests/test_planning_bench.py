"""The timing helpers the latency benchmark calls (astar_ms, dwa_ms): the query they time, and that they time it."""
from __future__ import annotations

import math

import numpy as np

from runtime.bench.control import bench_dwa, bench_poses
from runtime.mapping.layers import snapshot_from_tri
from runtime.mapping.snapshot import FREE, OCCUPIED, UNKNOWN, GridGeometry
from runtime.planning import plan
from runtime.bench.planning import across_scene_query, bench_astar

RES = 0.05


def u_scene():
    """A U-shaped corridor, the far arm's end unknown: the farthest reachable cell is at the end of the far arm."""
    tri = np.full((80, 80), OCCUPIED, np.uint8)
    tri[5:75, 5:25] = FREE
    tri[5:25, 5:75] = FREE
    tri[5:75, 55:75] = FREE
    tri[65:75, 55:75] = UNKNOWN
    geo = GridGeometry(RES, 0.0, 0.0, *tri.shape)
    return snapshot_from_tri(tri, geo, (0.75, 3.0), 0.0)


def test_across_scene_query_is_the_farthest_reachable_cell():
    snap = u_scene()
    start, goal = across_scene_query(snap)
    assert start == snap.robot_xy_m
    iy, ix = snap.geometry.cell_of(*goal)
    assert snap.reach_m[iy, ix] == np.nanmax(np.where(np.isfinite(snap.reach_m), snap.reach_m, np.nan))
    assert goal[0] > 2.75 and goal[1] > 2.0           # up the far arm, short of the unknown end
    path = plan(snap, start, goal)
    assert path.extra["length_m"] > 5.0


def test_bench_helpers_time_real_queries_and_cycles():
    snap = u_scene()
    a = bench_astar(snap, reps=5)
    d = bench_dwa(snap, reps=7)
    assert len(a) == 5 and len(d) == 7
    assert all(math.isfinite(x) and x > 0 for x in a + d)


def test_bench_poses_face_along_the_path():
    snap = u_scene()
    path = plan(snap, *across_scene_query(snap))
    poses = bench_poses(path, 10)
    assert len(poses) == 10
    assert math.hypot(poses[0].x_m - path.xy_m[0, 0], poses[0].y_m - path.xy_m[0, 1]) < 0.06
    # the first pose heads down the first leg of the U (towards -y), the last up the far arm (+y)
    assert math.sin(poses[0].yaw_rad) < -0.5 and math.sin(poses[-1].yaw_rad) > 0.5
