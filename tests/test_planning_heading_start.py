"""A path that starts along the robot's heading where it cannot turn (planning/heading_start.py), and the closed-loop
run it was made for (he_1605d751: a 0.70 m gap between a wall and a wall's end, at 29 degrees to the grid)."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from drivers.sim.harness.lockstep import LockstepSim, RunSpec
from drivers.sim.harness.runs import consistent, load_config
from runtime.mapping.snapshot import FREE, OCCUPIED
from runtime.planning import AStarPlanner, PlannerConfig
from runtime.planning.heading_start import off_heading, path_direction

from test_planning_astar import make_snapshot

GAP_MAP = Path(__file__).resolve().parent / "fixtures" / "maps" / "collisions" / "he_1605d7514052573d77a7381044dbbf1d.yaml"


def _wall_end_scene():
    """A wall along y = 0.9-1.0 m from x = 0 to 2.5 m; the robot above it heading +x, its right side 3 cm off the
    wall's face (centre 0.32 m: it cannot turn in place), the goal up and to the left."""
    tri = np.full((100, 100), FREE, np.uint8)
    tri[18:20, :50] = OCCUPIED
    return make_snapshot(tri), (1.5, 1.32), (2.2, 3.5)


def _cost_at(snap, xy) -> int:
    iy, ix = snap.geometry.cell_of(*xy)
    return int(snap.cost[iy, ix])


def test_beside_a_wall_the_path_runs_on_along_the_heading_to_where_the_robot_can_turn():
    snap, start, goal = _wall_end_scene()
    planner = AStarPlanner()
    plain = planner.plan(snap, start, goal)
    assert _cost_at(snap, start) > 0
    assert off_heading(path_direction(plain.xy_m), 0.0) > math.radians(45)      # the turn the body cannot make
    path = planner.plan(snap, start, goal, start_yaw_rad=0.0)
    lead = path.extra["heading_lead"]
    assert tuple(path.xy_m[1]) == pytest.approx(lead)
    assert lead[1] == pytest.approx(start[1]) and 2.5 < lead[0] < 3.0          # straight ahead, past the wall's end
    assert _cost_at(snap, lead) == 0 and _cost_at(snap, (lead[0] - 0.025, lead[1])) > 0   # the first such point
    assert tuple(path.xy_m[-1]) == pytest.approx(goal)
    seg = np.hypot(*np.diff(path.xy_m, axis=0).T)
    assert path.extra["length_m"] == pytest.approx(float(seg.sum()))
    assert path.extra["length_m"] > plain.extra["length_m"]


def test_facing_a_wall_the_path_backs_off_along_the_heading():
    tri = np.full((100, 100), FREE, np.uint8)
    tri[:, 48:50] = OCCUPIED                                  # a wall's face at x = 2.4 m
    snap = make_snapshot(tri)
    start, goal = (2.05, 2.5), (2.0, 4.5)                      # nose 4 cm from the face; the goal to the left
    path = AStarPlanner().plan(snap, start, goal, start_yaw_rad=0.0)
    lead = path.extra["heading_lead"]
    assert lead[1] == pytest.approx(start[1]) and 1.5 < lead[0] < start[0]
    assert _cost_at(snap, lead) == 0


@pytest.mark.parametrize("case", ["open", "along", "no_yaw", "off"])
def test_the_path_is_unchanged_where_the_robot_can_turn_or_is_lined_up(case):
    snap, start, goal = _wall_end_scene()
    config, yaw = PlannerConfig(), 0.0
    if case == "open":
        start = (1.5, 2.5)                                    # far from the wall: cost 0
    elif case == "along":
        goal = (4.5, 1.5)                                     # the path leaves along the heading
    elif case == "off":
        config = PlannerConfig(heading_lead_m=0.0)
    planner = AStarPlanner(config)
    plain = planner.plan(snap, start, goal)
    path = planner.plan(snap, start, goal, start_yaw_rad=None if case == "no_yaw" else yaw)
    assert "heading_lead" not in path.extra
    np.testing.assert_array_equal(path.xy_m, plain.xy_m)


def test_in_a_corridor_narrower_than_the_turning_circle_there_is_no_lead():
    """0.80 m between the walls' faces: the robot can turn nowhere in it within 1.5 m, so there is nothing to run
    to; the path (into a side opening) stays as it was."""
    tri = np.full((100, 100), FREE, np.uint8)
    tri[30:32, :] = OCCUPIED
    tri[48:50, :] = OCCUPIED                                  # faces at y = 1.6 and 2.4
    tri[48:50, 60:76] = FREE                                  # a side opening at x = 3.0-3.8
    snap = make_snapshot(tri)
    start, goal = (3.0, 2.0), (3.4, 3.5)
    planner = AStarPlanner()
    plain = planner.plan(snap, start, goal)
    path = planner.plan(snap, start, goal, start_yaw_rad=0.0)
    assert "heading_lead" not in path.extra
    np.testing.assert_array_equal(path.xy_m, plain.xy_m)


def test_negative_heading_lead_is_refused():
    with pytest.raises(ValueError, match="heading_lead_m"):
        PlannerConfig(heading_lead_m=-1.0)


def test_frontier_scan2d_seed7_drives_out_of_the_gap_instead_of_stalling_in_it():
    """Stalled from 33 s to 111 s (ten recoveries, 4.5 m from its goal), coverage 0.924; the nearest explorer too
    (0.928). Now two recoveries are left, at 10 s and 26 s, and none after: the second at the gap (a corner door),
    since a wall's one or two deep cells no longer take its turn lead away (lead_in.MIN_RUN_CELLS), and the
    robot, beside the wall, must first reach the turn point 0.4 m to its side. The room seen through a 0.62 m gap
    at the end is looked at from a second view point now (the first was visited; rescue.py): 0.944 -> 0.954."""
    settings, sim = consistent(*load_config(None), "scan2d")
    spec = RunSpec(map_yaml=GAP_MAP, explorer="frontier", seed=7, max_sim_s=120.0)
    result = LockstepSim(spec, settings, sim).run()
    recoveries = [e for e in result.runtime.events if e.kind == "recovery"]
    assert len(recoveries) <= 2 and result.collisions == 0
    assert all(e.stamp_s < 30.0 for e in recoveries)
    assert result.curve[-1][1] >= 0.95


def test_a_path_with_a_turn_lead_gets_no_heading_lead():
    """Near a corner door the path backs off to its turn point on purpose: no lead ahead of that."""
    from test_planning_astar import _corner_door_scene
    snap = _corner_door_scene()
    start = (1.7, 1.05)                                       # 0.3 m before the door, 4 cells off its axis
    plain = AStarPlanner().plan(snap, start, (3.2, 0.85))
    assert plain.extra["turns"] and _cost_at(snap, start) > 0
    for yaw in (math.pi / 2, -math.pi / 2, 0.0):
        path = AStarPlanner().plan(snap, start, (3.2, 0.85), start_yaw_rad=yaw)
        assert "heading_lead" not in path.extra
        np.testing.assert_array_equal(path.xy_m, plain.xy_m)
