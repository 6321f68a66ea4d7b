"""One connectivity rule for the map stage's reach, A* and the shared goal adapter: a cell with a finite ``reach_m``
is one A* plans to, a passable cell with an infinite one is one A* proves unreachable, and every goal the adapter
hands out is plannable. Scenes: walls rotated against the grid with doors a few centimetres wider than the robot
(their passable cells join only through diagonal squeezes) and unknown slivers between free areas."""
from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from runtime.explore.goal_adapter import GoalAdapter
from runtime.mapping.layers import snapshot_from_tri
from runtime.mapping.snapshot import FREE, OCCUPIED, UNKNOWN, GridGeometry
from runtime.planning.astar import AStarPlanner
from runtime.planning.failures import NoPathFound

RES = 0.05


def rotated_rooms(seed: int, size: int = 160, door_m: float | None = None, angle: float | None = None
                  ) -> tuple[np.ndarray, tuple[float, float]]:
    """A square room split by a wall at a (random) angle with one door (0.70-0.80 m wide unless given); a few
    unknown slivers and blobs. Returns (tri, robot_xy): the robot 1.25 m in front of the door."""
    rng = np.random.default_rng(seed)
    tri = np.full((size, size), FREE, np.uint8)
    cv2.rectangle(tri, (0, 0), (size - 1, size - 1), OCCUPIED, 2)
    angle = rng.uniform(0.2, 1.3) if angle is None else angle
    c = size / 2
    u = np.array([math.cos(angle), math.sin(angle)])
    door_c = rng.uniform(-20, 20)
    half_door = (rng.uniform(0.70, 0.80) if door_m is None else door_m) / RES / 2
    for a, b in ((-2 * size, door_c - half_door), (door_c + half_door, 2 * size)):
        p0, p1 = c + a * u, c + b * u
        cv2.line(tri, (int(round(p0[0])), int(round(p0[1]))), (int(round(p1[0])), int(round(p1[1]))), OCCUPIED, 2)
    for _ in range(3):                                   # unknown slivers (one cell wide) and blobs, off the door
        y, x = rng.integers(10, size - 10, 2)
        if np.hypot(x - c - door_c * u[0], y - c - door_c * u[1]) < 25:
            continue
        if rng.random() < 0.5:
            tri[y:y + rng.integers(5, 30), x] = UNKNOWN
        else:
            tri[y:y + 6, x:x + 6] = UNKNOWN
    n = np.array([-u[1], u[0]])
    robot = c + door_c * u + 25 * n
    return tri, ((robot[0] + 0.5) * RES, (robot[1] + 0.5) * RES)


def squeezed_door_scene(seed: int):
    """The narrowest door (1 cm steps) whose passable cells join the two rooms only through diagonal squeezes, for
    a wall at this seed's angle: (snapshot, robot_xy, a cell on the far side), or None if the angle has none."""
    for door_cm in range(62, 90):
        tri, robot = rotated_rooms(seed, door_m=door_cm / 100.0)
        geo = GridGeometry(RES, 0.0, 0.0, *tri.shape)
        snap = snapshot_from_tri(tri, geo, robot, 0.0)
        passable = ((snap.tri == FREE) & ~snap.lethal).view(np.uint8)
        iy, ix = geo.cell_of(*robot)
        _, l4 = cv2.connectedComponents(passable, connectivity=4)
        _, l8 = cv2.connectedComponents(passable, connectivity=8)
        far = np.argwhere((l8 == l8[iy, ix]) & (l4 != l4[iy, ix]))
        if (l4 == l4[iy, ix]).sum() > 1000 and len(far) > 1000:
            return snap, robot, tuple(int(v) for v in far[len(far) // 2])
    return None


@pytest.mark.parametrize("seed", range(6))
def test_finite_reach_is_exactly_where_astar_can_go(seed):
    tri, robot = rotated_rooms(seed)
    geo = GridGeometry(RES, 0.0, 0.0, *tri.shape)
    snap = snapshot_from_tri(tri, geo, robot, 0.0)
    passable = (snap.tri == FREE) & ~snap.lethal
    iy, ix = geo.cell_of(*robot)
    assert passable[iy, ix]
    planner = AStarPlanner()
    rng = np.random.default_rng(100 + seed)
    reachable = np.argwhere(np.isfinite(snap.reach_m))
    cut_off = np.argwhere(passable & np.isinf(snap.reach_m))
    assert len(reachable) > 1000
    for cell in reachable[rng.choice(len(reachable), 15, replace=False)]:
        path = planner.plan(snap, robot, geo.xy_of(*cell))
        assert path.extra["length_m"] > 0.0
    for cell in cut_off[rng.choice(len(cut_off), min(8, len(cut_off)), replace=False)]:
        with pytest.raises(NoPathFound):
            planner.plan(snap, robot, geo.xy_of(*cell))


def test_a_door_open_only_through_squeezes_is_reachable_and_plannable():
    # doors a little wider than the 0.62 m lethal diameter, rotated against the grid: their passable cells form a
    # diagonal staircase. reach_m and A* must both go through (they used to disagree: coarse reach did, A* not)
    scenes = [s for s in (squeezed_door_scene(seed) for seed in range(4)) if s is not None]
    assert len(scenes) >= 2
    planner = AStarPlanner()
    for snap, robot, far in scenes:
        assert np.isfinite(snap.reach_m[far])
        path = planner.plan(snap, robot, snap.geometry.xy_of(*far))
        assert path.extra["length_m"] > 1.0


@pytest.mark.parametrize("seed", range(3))
def test_every_adapted_goal_is_plannable(seed):
    tri, robot = rotated_rooms(seed)
    geo = GridGeometry(RES, 0.0, 0.0, *tri.shape)
    snap = snapshot_from_tri(tri, geo, robot, 0.0)
    adapter, planner = GoalAdapter(), AStarPlanner()
    rng = np.random.default_rng(seed)
    planned = 0
    for xy in rng.uniform(0.2, tri.shape[0] * RES - 0.2, size=(40, 2)):
        goal = adapter.snap(snap, float(xy[0]), float(xy[1]))
        if goal is None:
            continue
        planner.plan(snap, robot, goal)          # raises if the adapter handed out an unreachable cell
        planned += 1
    assert planned >= 10
