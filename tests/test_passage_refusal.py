"""Openings narrower than the body plus twice the footprint padding (0.58 + 2 x 0.02 m) are refused quickly and
cleanly (control/passage.py and Autonomy._gap_refused).

Before the check, such a door looked open to the planner (its lethal radius was 0.295 m, from
``passable_width_m`` = 0.66 m) while DWA never let the robot in: the robot stalled at the jamb through its
recoveries and the progress timeout, goal after goal, until the budget. Closed loop, lock-step, sensor noise on.
"""
from __future__ import annotations

import numpy as np
import pytest

from door_scenes import DoorScene
from drivers.sim.harness.lockstep import LockstepSim, RunSpec
from drivers.sim.sim_config import SimSensorConfig
from runtime.control.footprint import ObstacleWindow
from runtime.control.passage import Barrier, PassageConfig, disc_radius_m, find_barrier, passes_near
from runtime.mapping.layers import snapshot_from_tri
from runtime.mapping.snapshot import FREE, OCCUPIED, GridGeometry
from runtime.robot import RobotGeometry
from runtime.settings import Settings

RADIUS_M = disc_radius_m(RobotGeometry(), PassageConfig())


def wall_with_door(door_cells: int) -> ObstacleWindow:
    """A 5 cm grid, a 3-cell wall at x in [2.5, 2.65) with a door of ``door_cells`` cells centred at y = 2.5."""
    tri = np.full((100, 100), FREE, np.uint8)
    tri[:, 50:53] = OCCUPIED
    lo = 50 - door_cells // 2
    tri[lo:lo + door_cells, 50:53] = FREE
    snap = snapshot_from_tri(tri, GridGeometry(0.05, 0.0, 0.0, 100, 100), (1.5, 2.5), 0.0)
    return ObstacleWindow.around(snap, 1.5, 2.5, 2.5)


def test_the_disc_is_the_half_width_plus_half_the_padding():
    assert RADIUS_M == pytest.approx(0.30)


def test_a_door_narrower_than_the_disc_is_a_barrier_at_the_door_and_a_wider_one_is_not():
    straight = np.array([[1.5, 2.5], [4.0, 2.5]])
    barrier = find_barrier(wall_with_door(12), straight, 1.5, 2.5, RADIUS_M)      # 0.60 m
    assert barrier is not None and 2.3 < barrier.x_m < 2.7 and barrier.y_m == pytest.approx(2.5)
    assert find_barrier(wall_with_door(14), straight, 1.5, 2.5, RADIUS_M) is None  # 0.70 m


def test_a_path_that_backs_off_to_a_turn_point_is_checked_from_there_too():
    """A turn lead (planning/lead_in.py): the robot 0.5 m before a 0.50 m door, its path 0.7 m back to the turn
    point first: the door lies beyond ``ahead_m`` (1.5 m) along the path from the robot (1.9 m), not from the turn
    point (1.2 m)."""
    from runtime.control.passage import check_path
    tri = np.full((100, 100), FREE, np.uint8)
    tri[:, 50:53] = OCCUPIED
    tri[45:55, 50:53] = FREE                                  # 0.50 m of squares (0.55 m as centres), y = 2.5
    robot = (2.0, 2.7)
    snap = snapshot_from_tri(tri, GridGeometry(0.05, 0.0, 0.0, 100, 100), robot, 0.0)
    turn = (1.3, 2.6)
    path = np.array([robot, turn, [1.6, 2.5], [4.0, 2.5]])
    assert check_path(snap, path, *robot, RADIUS_M) is None
    barrier = check_path(snap, path, *robot, RADIUS_M, also_from=(turn,))
    assert barrier is not None and 2.3 < barrier.x_m < 2.7


def test_from_a_turn_point_farther_back_the_band_runs_on_past_the_robot():
    """A corner door's turn point lies 1.6-1.9 m before the door: from there ``ahead_m`` (1.5 m) stopped short of
    it, and a 0.60 m door was tried for 76 s. The band from a turn point runs to ``near_m`` past the robot."""
    from runtime.control.passage import check_path
    tri = np.full((100, 100), FREE, np.uint8)
    tri[:, 50:53] = OCCUPIED
    tri[45:55, 50:53] = FREE                                  # the 0.50 m door at x = 2.5
    robot = (2.0, 2.7)
    snap = snapshot_from_tri(tri, GridGeometry(0.05, 0.0, 0.0, 100, 100), robot, 0.0)
    turn = (0.6, 2.6)                                         # 1.9 m of path from the turn point to the door
    path = np.array([robot, turn, [1.0, 2.5], [4.0, 2.5]])
    from_turn = np.hypot(*(path[2] - path[1])) + (2.5 - path[2][0])
    assert from_turn > PassageConfig().ahead_m + 0.3                   # the door lies past ahead_m from the turn
    barrier = check_path(snap, path, *robot, RADIUS_M, also_from=(turn,))
    assert barrier is not None and 2.3 < barrier.x_m < 2.7


def test_a_square_no_return_explains_counts_as_its_centre_so_a_doubt_of_half_a_cell_refuses_nothing():
    """check_path's window: a jamb cell seen from behind is a square up to half a cell into the door; a door
    refused on it stays refused for the run. As centre points, the 0.60 m door of squares measures 0.65 m (one
    cell more) and passes the disc; a 0.50 m one is still a barrier; cells with points keep them."""
    straight = np.array([[1.5, 2.5], [4.0, 2.5]])
    squares = wall_with_door(12)
    centres = squares.unexplained_as_centres()
    assert len(squares.point_uv) == 0 and len(centres.point_uv) == int(squares.occ.sum())
    uv = centres.point_uv
    assert np.all(uv - np.floor(uv) == 0.5)                                        # each at its cell's centre
    assert find_barrier(squares, straight, 1.5, 2.5, RADIUS_M) is not None
    assert find_barrier(centres, straight, 1.5, 2.5, RADIUS_M) is None
    assert find_barrier(wall_with_door(10).unexplained_as_centres(), straight, 1.5, 2.5, RADIUS_M) is not None
    assert centres.unexplained_as_centres() is centres                             # nothing left to replace
    start = centres.point_start
    occupied = np.flatnonzero(centres.occ.ravel())
    assert np.all(start[occupied + 1] - start[occupied] == 1) and start[-1] == len(occupied)


def test_measured_points_stay_where_they_are_beside_the_added_centres():
    occ = np.zeros((3, 4), np.uint8)
    occ[0, 1] = occ[1, 2] = occ[2, 0] = 1                   # cells 1, 6 and 8; cell 6 holds two measured points
    start = np.zeros(13, np.int64)
    start[7:] = 2
    pts = np.array([[2.1, 1.2], [2.9, 1.8]])
    window = ObstacleWindow(occ=occ, dist_m=np.zeros(occ.shape, np.float32), origin_x_m=0.0, origin_y_m=0.0,
                            resolution_m=0.05, point_start=start, point_uv=pts)
    got = window.unexplained_as_centres()
    cells = {c: got.point_uv[got.point_start[c]:got.point_start[c + 1]].tolist() for c in range(12)}
    assert cells[1] == [[1.5, 0.5]] and cells[6] == pts.tolist() and cells[8] == [[0.5, 2.5]]
    assert sum(len(v) for v in cells.values()) == 4


def test_a_path_a_few_cm_off_the_doors_middle_and_a_sharp_turn_into_it_still_pass():
    window = wall_with_door(14)
    assert find_barrier(window, np.array([[1.5, 2.45], [4.0, 2.45]]), 1.5, 2.45, RADIUS_M) is None
    # along the wall, then a 90 degree turn through the door (a pruned A* path's corner)
    turn = np.array([[2.1, 1.0], [2.1, 2.5], [3.5, 2.5]])
    assert find_barrier(window, turn, 2.1, 1.0, RADIUS_M, PassageConfig(ahead_m=3.0)) is None


def test_a_robot_whose_own_end_is_blocked_gets_no_verdict():
    # standing 0.2 m from the wall face, off the door: its own disc touches, so the check says nothing
    window = wall_with_door(12)
    assert find_barrier(window, np.array([[2.3, 1.0], [2.3, 2.5], [4.0, 2.5]]), 2.3, 1.0, RADIUS_M) is None


def test_the_goal_end_within_the_tolerance_is_not_checked():
    window = wall_with_door(14)
    to_the_wall = np.array([[1.5, 1.0], [2.3, 1.0]])          # ends 0.2 m off the wall face: the disc touches
    assert find_barrier(window, to_the_wall, 1.5, 1.0, RADIUS_M) is not None
    assert find_barrier(window, to_the_wall, 1.5, 1.0, RADIUS_M, stop_short_m=0.35) is None


def test_passes_near_finds_a_refused_barrier_on_a_later_path():
    gaps = [Barrier(2.5, 2.5, 1.0)]
    assert passes_near(np.array([[1.0, 2.6], [4.0, 2.6]]), gaps, 0.3) == gaps[0]
    assert passes_near(np.array([[1.0, 1.0], [4.0, 1.0]]), gaps, 0.3) is None


@pytest.mark.parametrize("scene", [
    DoorScene("two_rooms", 0.60, 0.0),
    DoorScene("two_rooms", 0.62, 10.0, 0.025),
    DoorScene("side_door", 0.60, 0.0),
], ids=lambda s: s.name)
def test_a_door_narrower_than_the_padded_body_is_refused_within_30_s_without_contact(tmp_path, scene):
    spec = RunSpec(map_yaml=scene.write(tmp_path), explorer="frontier", seed=3, max_sim_s=90.0)
    result = LockstepSim(spec, Settings(), SimSensorConfig(sensor="scan2d")).run()
    aut = result.runtime.autonomy
    events = [e for e in result.runtime.events if e.source == "autonomy"]
    refusals = [e.stamp_s for e in events if e.kind == "gap_too_narrow"]
    assert result.collisions == 0
    assert not any(scene.far_side(x, y) for x, y in result.trajectory[:, 1:3])
    assert refusals and refusals[0] <= 30.0, [(e.stamp_s, e.kind) for e in events]
    # cleanly: no recovery, no stall, no back-and-forth at the door before it was refused
    assert aut.recoveries == 0 and not any(e.kind in ("goal_stalled", "goal_blocked") for e in events)
    # ... and the explorer moved on: the run ended on its own, long before the budget
    assert result.termination in ("all_blacklisted", "no_frontier", "coverage") and result.sim_s < 60.0
    assert aut.refused_gaps and aut.outcomes["failed"] >= 1
