"""The door entry (control/entry.py): approach the entry point, turn onto the axis in place, then drive in.

Unit tests of the phases on hand-made paths; the closed-loop proof is the side-door cases of test_door_scenes.py
and the slow sweep.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from runtime.control import DwaController
from runtime.control.entry import ALIGN, APPROACH, DoorEntry, EntryConfig
from runtime.mapping.layers import snapshot_from_tri
from runtime.mapping.snapshot import FREE, OCCUPIED, GridGeometry
from runtime.messages import Path, Pose2D

ENTRY = (3.0, 0.0, math.pi / 2)      # on a corridor's centre line, facing a door in its left wall


def side_door_path(entry=ENTRY) -> Path:
    """Along the corridor (y = 0) to the entry point, then up through the door."""
    xy = np.array([[0.0, 0.0], [entry[0], entry[1]], [entry[0], 1.5]])
    return Path(stamp_s=0.0, xy_m=xy, extra={"entries": (entry,)})


def test_the_approach_ends_at_the_entry_point_with_a_tight_tolerance():
    entry = DoorEntry()
    step = entry.step(side_door_path(), Pose2D(0.0, 2.0, 0.0, 0.0), now=0.0)
    assert step.phase == APPROACH and step.turn_to_yaw_rad is None
    assert step.tolerance_m == EntryConfig().reach_m
    assert np.allclose(step.path.xy_m[-1], ENTRY[:2])            # the path is cut at the entry point
    assert len(step.path.xy_m) == 2


def test_at_the_entry_point_the_robot_turns_onto_the_axis_then_drives_the_whole_path():
    entry, path = DoorEntry(), side_door_path()
    entry.step(path, Pose2D(0.0, 2.0, 0.0, 0.0), now=0.0)
    step = entry.step(path, Pose2D(1.0, 2.985, 0.01, 0.2), now=1.0)         # within reach_m
    assert step.phase == ALIGN and step.turn_to_yaw_rad == pytest.approx(math.pi / 2)
    step = entry.step(path, Pose2D(2.0, 2.985, 0.01, 1.0), now=2.0)          # still turning
    assert step.phase == ALIGN
    step = entry.step(path, Pose2D(3.0, 2.985, 0.01, math.pi / 2 - 0.03), now=3.0)   # aligned
    assert step.phase == "" and step.path is path and entry.entries_done == 1


def test_an_approach_stuck_a_few_cm_short_of_the_point_turns_there():
    """A non-holonomic robot 6 cm beside the point may creep at it for ever (side door 0.76 m: 1 cm a second, 4
    recoveries, 32 s). Within settle_m, having moved under settle_move_m and turned under settle_turn_rad for
    settle_s, it counts as arrived. A robot turning in place there (to back onto the point) is not stuck."""
    cfg = EntryConfig()
    entry, path = DoorEntry(), side_door_path()
    assert entry.step(path, Pose2D(0.0, 2.0, 0.0, 0.0), now=0.0).phase == APPROACH
    x = 3.0 - cfg.settle_m + 0.04                                 # 6 cm short, on the corridor's line
    for k in range(5):                                            # turning in place 0.3 rad every 0.5 s
        assert entry.step(path, Pose2D(1.0 + 0.5 * k, x, 0.0, 0.3 * k), now=1.0 + 0.5 * k).phase == APPROACH
    t = 3.0
    for k in range(4):                                            # creeping 5 mm every 0.5 s, not turning
        assert entry.step(path, Pose2D(t + 0.5 * k, x + 0.005 * k, 0.0, 1.2), now=t + 0.5 * k).phase == APPROACH
    step = entry.step(path, Pose2D(t + 2.0, x + 0.019, 0.0, 1.2), now=t + 2.0)
    assert step.phase == ALIGN and step.turn_to_yaw_rad == pytest.approx(math.pi / 2)
    again = DoorEntry()
    again.step(path, Pose2D(0.0, 2.0, 0.0, 0.0), now=0.0)
    again.step(path, Pose2D(1.0, x, 0.0, 0.0), now=1.0)
    assert again.step(path, Pose2D(2.0, 2.8, 0.0, 0.0), now=2.0).phase == APPROACH      # 20 cm: out again
    assert again.step(path, Pose2D(3.5, x, 0.0, 0.0), now=3.5).phase == APPROACH        # the clock restarts


def test_a_replanned_path_through_the_same_door_does_not_stop_the_robot_again():
    entry = DoorEntry()
    entry.step(side_door_path(), Pose2D(0.0, 2.0, 0.0, 0.0), now=0.0)
    entry.step(side_door_path(), Pose2D(1.0, 3.0, 0.0, 0.0), now=1.0)
    entry.step(side_door_path(), Pose2D(2.0, 3.0, 0.0, math.pi / 2), now=2.0)
    moved = (3.02, 0.05, math.pi / 2 + 0.02)                     # the next replan names it 5 cm away
    step = entry.step(side_door_path(moved), Pose2D(3.0, 3.0, 0.05, math.pi / 2), now=3.0)
    assert step.phase == "" and entry.entries_done == 1


def test_a_robot_back_at_a_door_from_elsewhere_stops_at_its_entry_again():
    """Remembered while the robot stays near (replans do not stop it twice), forgotten once it is farther than
    forget_m: through a door, out again, and back 25 s later it had driven in without the stop, 37 degrees
    askew (he_76ef973a)."""
    entry, path = DoorEntry(), side_door_path()
    entry.step(path, Pose2D(0.0, 2.0, 0.0, 0.0), now=0.0)
    entry.step(path, Pose2D(1.0, 3.0, 0.0, 0.0), now=1.0)
    entry.step(path, Pose2D(2.0, 3.0, 0.0, math.pi / 2), now=2.0)          # aligned: finished
    assert entry.entries_done == 1
    assert entry.step(path, Pose2D(3.0, 2.2, 0.0, 0.0), now=3.0).phase == ""     # 0.8 m back: still finished
    entry.step(Path(stamp_s=4.0, xy_m=np.array([[0.5, 0.0], [0.0, 0.0]])), Pose2D(4.0, 0.5, 0.0, math.pi), 4.0)
    step = entry.step(path, Pose2D(25.0, 2.0, 0.0, 0.0), now=25.0)          # was 2.5 m away: forgotten
    assert step.phase == APPROACH and np.allclose(step.path.xy_m[-1], ENTRY[:2])


def test_an_entry_behind_the_robot_or_off_its_path_or_too_far_is_ignored():
    entry = DoorEntry()
    past = Pose2D(0.0, 3.0, 0.2, math.pi / 2)                    # beyond the point along the axis already
    assert entry.step(side_door_path(), past, now=0.0).phase == ""
    off = Path(stamp_s=0.0, xy_m=np.array([[0.0, 0.0], [3.0, -1.0]]), extra={"entries": (ENTRY,)})
    assert entry.step(off, Pose2D(0.0, 1.0, 0.0, 0.0), now=0.0).phase == ""
    assert entry.step(side_door_path(), Pose2D(0.0, -1.0, 0.0, 0.0), now=0.0).phase == ""   # 4 m away
    assert DoorEntry(EntryConfig(enabled=False)).step(side_door_path(), Pose2D(0.0, 2.0, 0.0, 0.0), 0.0).phase == ""


def test_a_point_the_path_backs_off_to_is_approached_though_the_robot_is_past_it_along_the_axis():
    """A turn lead (planning/lead_in.py): the robot near a corner door, beyond the entry point along its axis and in
    its lane, and the path runs back to the point first, then on to the door: not passed."""
    entry_point = (2.7, 0.6, math.radians(-10.0))
    xy = np.array([[3.7, 0.65], [2.7, 0.6], [3.5, 0.46], [4.5, 0.46]])
    path = Path(stamp_s=0.0, xy_m=xy, extra={"entries": (entry_point,)})
    robot = Pose2D(0.0, 3.7, 0.65, math.radians(-60.0))
    assert DoorEntry()._passed(entry_point, robot, Path(stamp_s=0.0, xy_m=xy[[0, 2, 3]]))   # the lane test alone
    step = DoorEntry().step(path, robot, now=0.0)
    assert step.phase == APPROACH and np.allclose(step.path.xy_m[-1], entry_point[:2])


def test_at_a_turn_point_the_robot_turns_onto_the_merge_point_from_where_it_stands():
    """A turn lead's point counts as reached within turn_reach_m (10 cm): from 10 cm above it the planned -10 deg
    would meet the axis at the door's face (corner door 0.70 m / 2.5 cm: 6 cm off the axis there, 5 recoveries),
    so the turn heads for the merge point itself."""
    turn, merge = (2.78, 0.60), (3.35, 0.50)
    entry_point = (*turn, math.atan2(merge[1] - turn[1], merge[0] - turn[0]))
    xy = np.array([[2.2, 2.2], turn, merge, [4.5, 0.5]])
    path = Path(stamp_s=0.0, xy_m=xy, extra={"entries": (entry_point,), "turns": ((*turn, *merge),)})
    robot = Pose2D(1.0, 2.778, 0.695, -1.5)                                       # 9.5 cm above the point
    step = DoorEntry().step(path, robot, now=1.0)
    assert step.phase == ALIGN
    expected = math.atan2(merge[1] - robot.y_m, merge[0] - robot.x_m)
    assert step.turn_to_yaw_rad == pytest.approx(expected) and expected < entry_point[2] - math.radians(5)
    plain = Path(stamp_s=0.0, xy_m=xy, extra={"entries": (entry_point,)})       # not a turn lead: the entry's own
    near = Pose2D(1.0, 2.79, 0.61, -1.5)                                          # within reach_m
    step = DoorEntry().step(plain, near, now=1.0)
    assert step.phase == ALIGN and step.turn_to_yaw_rad == pytest.approx(entry_point[2], abs=1e-9)


def test_an_entry_that_takes_too_long_is_given_up():
    entry = DoorEntry(EntryConfig(max_s=5.0))
    assert entry.step(side_door_path(), Pose2D(0.0, 2.0, 0.0, 0.0), now=0.0).phase == APPROACH
    assert entry.step(side_door_path(), Pose2D(4.0, 2.1, 0.0, 0.0), now=4.0).phase == APPROACH
    assert entry.step(side_door_path(), Pose2D(6.0, 2.2, 0.0, 0.0), now=6.0).phase == ""


def test_the_entry_config_is_validated():
    with pytest.raises(ValueError, match="reach_m"):
        EntryConfig(reach_m=0.0)
    with pytest.raises(ValueError, match="settle_s"):
        EntryConfig(settle_s=0.0)


def corridor(width_cells: int = 20) -> np.ndarray:
    tri = np.full((60, 100), FREE, np.uint8)
    tri[:20, :] = OCCUPIED
    tri[20 + width_cells:, :] = OCCUPIED
    return tri


def test_the_turn_in_place_heads_for_the_axis_at_the_limits_and_stops_on_it():
    tri = corridor(20)                                          # 1.0 m: the 0.42 m circle fits on the centre line
    snap = snapshot_from_tri(tri, GridGeometry(0.05, 0.0, 0.0, *tri.shape), (0.0, 0.0), 0.0)
    ctl = DwaController()
    alpha = ctl.robot.max_alpha_radps2 * ctl.config.control_period_s
    pose = Pose2D(0.0, 2.5, 1.5, 0.0)
    cmd = ctl.rotate_in_place(snap, pose, (0.0, 0.0), math.pi / 2, 0.0)
    assert cmd.v_mps == 0.0 and cmd.omega_radps == pytest.approx(alpha)   # ramping up, towards +pi/2
    cmd = ctl.rotate_in_place(snap, pose, (0.1, 1.5), -math.pi / 2, 0.0)
    assert cmd.omega_radps == pytest.approx(1.5 - alpha)                  # the other way: braking first
    assert cmd.v_mps == pytest.approx(0.0)                                # v brakes at 2 m/s^2 from 0.1
    near = Pose2D(0.0, 2.5, 1.5, math.pi / 2 - 0.01)
    cmd = ctl.rotate_in_place(snap, near, (0.0, 0.3), math.pi / 2, 0.0)
    assert 0.0 < cmd.omega_radps <= math.sqrt(ctl.robot.max_alpha_radps2 * 0.01) + 1e-9   # slowing onto it


def test_the_turn_in_place_is_refused_where_the_circumscribed_circle_touches_a_wall():
    tri = corridor(17)                                          # 0.85 m: the 0.44 m padded circle does not fit
    snap = snapshot_from_tri(tri, GridGeometry(0.05, 0.0, 0.0, *tri.shape), (0.0, 0.0), 0.0)
    assert DwaController().rotate_in_place(snap, Pose2D(0.0, 2.5, 1.425, 0.0), (0.0, 0.0), 1.0, 0.0) is None


def test_the_entry_point_is_centred_between_the_jambs():
    """The planner's point may lie a cell off the door's middle (its axis runs through a cell centre); the entry
    moves it across the axis to midway between the sides (here cell squares: x in [2.5, 3.15) free)."""
    from runtime.control.entry import centre_on_opening
    tri = np.full((100, 100), OCCUPIED, np.uint8)
    tri[20:40, 2:98] = FREE                      # the corridor, y in [1.0, 2.0)
    tri[40:43, 50:63] = FREE                     # the door in its upper wall
    tri[43:98, 30:90] = FREE
    snap = snapshot_from_tri(tri, GridGeometry(0.05, 0.0, 0.0, *tri.shape), (1.0, 1.5), 0.0)
    x, y, yaw = centre_on_opening(snap, (2.785, 1.5, math.pi / 2))
    assert x == pytest.approx(2.825, abs=0.005) and y == pytest.approx(1.5, abs=0.005) and yaw == math.pi / 2
    tilted = centre_on_opening(snap, (2.86, 1.5, math.pi / 2 + 0.02))        # a slightly tilted axis: same
    assert tilted[0] == pytest.approx(2.825, abs=0.015)
    open_room = np.full((100, 100), FREE, np.uint8)                          # nothing either side: unchanged
    snap2 = snapshot_from_tri(open_room, GridGeometry(0.05, 0.0, 0.0, 100, 100), (1.0, 1.5), 0.0)
    assert centre_on_opening(snap2, (2.785, 1.5, math.pi / 2)) == (2.785, 1.5, math.pi / 2)


def test_a_path_that_no_longer_goes_through_the_door_forgets_its_entry_without_finishing_it():
    """The explorer re-chooses its goal about every second; a goal elsewhere and then the door's again must stop
    the robot at the door again."""
    entry = DoorEntry()
    assert entry.step(side_door_path(), Pose2D(0.0, 2.0, 0.0, 0.0), now=0.0).phase == APPROACH
    elsewhere = Path(stamp_s=1.0, xy_m=np.array([[2.0, 0.0], [2.0, -3.0]]), extra={"entries": ()})
    assert entry.step(elsewhere, Pose2D(1.0, 2.0, 0.0, 0.0), now=1.0).phase == ""
    assert entry.step(side_door_path(), Pose2D(2.0, 2.0, 0.0, 0.0), now=2.0).phase == APPROACH
    assert entry.entries_done == 0
