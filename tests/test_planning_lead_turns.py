"""The lead-ins at doors the robot cannot turn in (planning/lead_in.py): the turn lead beside a corner door's axis,
kept from one plan to the next (``PlannerConfig.turn_leads``, on by default since the door sweep of 2026-12-25), and
a straight tight run moved onto its opening's centre line (``centre_runs``, off: lead_in.py says why)."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from drivers.sim.harness.lockstep import LockstepSim, RunSpec
from drivers.sim.harness.runs import consistent, load_config
from runtime.mapping.snapshot import FREE, OCCUPIED
from runtime.planning import AStarPlanner, PlannerConfig, plan

from test_planning_astar import _corner_door_scene, _door_scene, _straight_before, make_snapshot

TURNS = PlannerConfig(turn_leads=True, centre_runs=True)     # as the door sweeps ran them
CENTRE = PlannerConfig(centre_runs=True)
CORNER_DOOR_MAP = (Path(__file__).resolve().parent / "fixtures" / "maps" / "collisions"
                   / "he_18ba005a3e803acdb2a601310c6bf99e.yaml")


def _turn_lead(path, face_x: float = 2.0, axis_y: float = 0.85):
    """The entry's turn point and the merge angle (deg) of a corner door's path, checked: the entry lies on the
    path beside the axis, where the cost is 0, the path then runs straight onto the axis at a shallow angle and on
    along it for half a metre or more before the face."""
    (ex, ey, eyaw), = path.extra["entries"]
    xy = path.xy_m
    k = int(np.argmin(np.hypot(xy[:, 0] - ex, xy[:, 1] - ey)))
    assert np.hypot(xy[k, 0] - ex, xy[k, 1] - ey) < 1e-9                 # a vertex of the path
    merge = xy[k + 1]
    assert abs(merge[1] - axis_y) < 0.02 and ey - axis_y >= 0.1             # on the axis; the turn point beside it
    angle = math.degrees(math.atan2(ey - merge[1], merge[0] - ex))
    assert eyaw == pytest.approx(-math.radians(angle))                     # the entry heads for the merge point
    assert _straight_before(xy, face_x, axis_y, tol=0.03) >= 0.5
    return (ex, ey), angle


def test_a_corner_door_gets_a_turn_lead_beside_its_axis_and_its_entry_stop_there():
    """Beside the wall that runs on along a corner door's axis (0.35 m from it) the robot can turn in place
    nowhere on the axis (it stalled there, the turn blocked; and arriving square at the axis it had to turn nose
    to the wall). The lead-in is a turn point beside the axis, where it can turn, merging onto the axis at 10-20
    degrees half a metre or more before the door; the door entry stops and turns there. From near the door the
    path backs off to it. Where no turn point fits (a narrow corridor leading to the door), the longest straight
    run up to ``LONG_LEAD`` lead lengths, and no entry."""
    snap = _corner_door_scene()
    (tx, ty), angle = _turn_lead(plan(snap, (1.0, 3.0), (3.2, 0.85), TURNS))
    assert 10.0 - 1.0 <= angle <= 20.0 + 1.0 and tx < 1.5
    near = plan(snap, (1.7, 1.05), (3.2, 0.85), TURNS)                              # 0.3 m before the door's face
    (nx, _), _ = _turn_lead(near)
    assert nx < 1.7 - 0.3                                                    # backs off to line up
    square = plan(_door_scene(), (1.2, 3.2), (3.2, 2.025), TURNS)       # a door mid-wall: the usual half metre
    assert len(square.extra["entries"]) == 1
    assert _straight_before(square.xy_m, 2.0, 2.025) < 0.8
    tri = snap.tri.copy()
    tri[26:, :40] = OCCUPIED                                     # the room before the door: a corridor 0.8 m wide
    corridor = plan(make_snapshot(tri), (0.5, 0.9), (3.2, 0.85), TURNS)
    assert _straight_before(corridor.xy_m, 2.0, 0.85, tol=0.03) >= 0.95
    assert corridor.extra["entries"] == ()


def test_a_straight_tight_run_lies_on_the_openings_centre_line():
    """A 12-cell door (y in [1.75, 2.35), middle 2.05) has two free cells across at its narrowest, centres 2.025
    and 2.075; the search's run wanders between them (a corner door's ran 4.5 cm off its middle, its whole margin).
    Moved onto the middle between the lethal cells either side, the run and its lead-in lie on y = 2.05."""
    tri = np.full((80, 80), FREE, np.uint8)
    tri[:, 40:43] = OCCUPIED
    tri[35:47, 40:43] = FREE
    path = plan(make_snapshot(tri), (1.2, 3.2), (3.2, 1.6), CENTRE)
    xy = path.xy_m
    inside = xy[(xy[:, 0] > 1.9) & (xy[:, 0] < 2.25)]
    assert len(inside) >= 2 and np.allclose(inside[:, 1], 2.05, atol=1e-6)
    assert _straight_before(xy, 2.0, 2.05, tol=0.005) >= 0.25
    (ex, ey, _), = path.extra["entries"]
    assert ey == pytest.approx(2.05, abs=0.005)


def test_a_previous_turn_lead_is_kept_while_it_still_serves_and_dropped_when_it_does_not():
    """From one replan to the next the opening's first cell and axis move a cell or a degree; the turn point moved
    0.3-0.6 m, or the turn lead came and went, and the robot turned for one point, then another. A planner given
    the last path's turns keeps one that still fits (merge point on the axis, turn point of cost 0, clear), from
    another start too; not one whose turn point has become an obstacle."""
    snap = _corner_door_scene()
    planner = AStarPlanner(TURNS)
    first = planner.plan(snap, (1.0, 3.0), (3.2, 0.85))
    (turn,) = first.extra["turns"]
    moved = (turn[0] - 0.15, turn[1] + 0.05, turn[2] - 0.10, turn[3])            # a nearby turn from before
    again = planner.plan(snap, (1.4, 2.6), (3.2, 0.85), prefer_turns=(moved,))
    assert again.extra["turns"] == (pytest.approx(moved),)
    fresh = planner.plan(snap, (1.4, 2.6), (3.2, 0.85))
    assert fresh.extra["turns"] != again.extra["turns"]                             # it would have chosen another
    tri = snap.tri.copy()
    iy, ix = snap.geometry.cell_of(moved[0], moved[1])
    tri[iy - 1:iy + 2, ix - 1:ix + 2] = OCCUPIED                                     # a box where that turn was
    blocked = planner.plan(make_snapshot(tri), (1.4, 2.6), (3.2, 0.85), prefer_turns=(moved,))
    assert all(abs(t[0] - moved[0]) + abs(t[1] - moved[1]) > 0.1 for t in blocked.extra["turns"])


def test_on_by_default_and_off_a_corner_door_gets_the_long_straight_lead_in_and_no_entry():
    snap = _corner_door_scene()
    assert PlannerConfig().turn_leads and not PlannerConfig().centre_runs
    assert plan(snap, (1.0, 3.0), (3.2, 0.85)).extra["turns"]
    path = plan(snap, (1.0, 3.0), (3.2, 0.85), PlannerConfig(turn_leads=False))
    assert _straight_before(path.xy_m, 2.0, 0.85, tol=0.03) >= 0.95
    assert path.extra["entries"] == () and path.extra["turns"] == ()


def test_a_robot_lined_up_on_a_corner_doors_axis_drives_straight_in_instead_of_backing_to_a_turn_point():
    """Half a metre before a corner door, 2.5 cm off its path's axis: heading in (within ``LINED_UP_DEG``) the path
    runs straight to the door, no turn lead and no entry stop behind the robot; heading 7 degrees off, with no
    heading given, or with ``straight_in`` off (what the autonomy asks after a recovery: the straight attempt
    failed), the path still backs off to a turn point."""
    snap = _corner_door_scene()
    start, goal = (1.5, 0.90), (3.2, 0.85)
    planner = AStarPlanner()
    for yaw_deg in (0.0, 4.0):
        path = planner.plan(snap, start, goal, start_yaw_rad=math.radians(yaw_deg))
        assert path.extra["turns"] == () and path.extra["entries"] == ()
        assert path.xy_m[1][0] > 1.85 and abs(path.xy_m[1][1] - 0.875) < 0.01      # straight on to the door
    for yaw, straight_in in ((math.radians(7.0), True), (None, True), (0.0, False)):
        path = planner.plan(snap, start, goal, start_yaw_rad=yaw, straight_in=straight_in)
        (turn,) = path.extra["turns"]
        assert turn[0] < 1.0 and path.xy_m[1][0] < 1.0                              # backs off to line up


def test_frontier_scan2d_seed7_leaves_the_room_through_its_corner_door():
    """he_18ba005a: a room entered through a 0.70 m door in its corner (35 degrees to the odom grid); leaving it,
    the robot stood square on the door's axis 0.25 m from its jambs, and each plan sent it back 0.8 m to a turn
    point: to and fro in the door's mouth from 21 s, five recoveries, the goal failed twice, coverage 0.563. Lined
    up, it now drives straight out (done by 30 s when this was written, no recoveries)."""
    settings, sim = consistent(*load_config(None), "scan2d")
    spec = RunSpec(map_yaml=CORNER_DOOR_MAP, explorer="frontier", seed=7, max_sim_s=60.0)
    result = LockstepSim(spec, settings, sim).run()
    assert result.collisions == 0 and result.runtime.autonomy.recoveries <= 1
    assert result.curve[-1][1] >= 0.95
