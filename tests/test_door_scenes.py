"""Closed loop (lock-step, sensor noise on) through doors the 0.58 m robot fits, from the door-scene generator.

Each CI case failed before the footprint test used the returns themselves (sub-cell walls), the planner's lethal
radius came from ``RobotGeometry.passable_width_m`` and A* stopped cutting chords into tight openings: the robot
stopped at the door (``all_blacklisted``, the far room never entered) or stalled nose-first at a jamb through 15
recoveries. The whole 0.60-0.80 m sweep is ``slow`` (test_door_sweep.py).
"""
from __future__ import annotations

import numpy as np
import pytest

from door_scenes import TRUTH_RES_M, DoorScene, widths_m
from drivers.sim.harness.lockstep import LockstepSim, RunSpec
from drivers.sim.sim_config import SimSensorConfig
from runtime.mapping.mapio import FREE, load_map
from runtime.settings import Settings


def drive(scene: DoorScene, tmp_path, sensor: str = "scan2d", max_sim_s: float = 90.0, seed: int = 3):
    spec = RunSpec(map_yaml=scene.write(tmp_path), explorer="frontier", seed=seed, max_sim_s=max_sim_s)
    return LockstepSim(spec, Settings(), SimSensorConfig(sensor=sensor)).run()


def through(scene: DoorScene, result) -> bool:
    return any(scene.far_side(x, y) for x, y in result.trajectory[:, 1:3])


@pytest.mark.parametrize("scene,sensor", [
    (DoorScene("two_rooms", 0.66, 10.0), "scan2d"),            # was refused by the planner (all_blacklisted)
    (DoorScene("two_rooms", 0.70, 10.0, 0.025), "scan2d"),     # ... at another sub-cell offset
    (DoorScene("two_rooms", 0.70, 27.0), "scan2d"),            # was 5 failed goals, 15 recoveries at the jamb
    (DoorScene("two_rooms", 0.68, 27.0, 0.025), "scan2d"),
    (DoorScene("two_rooms", 0.66, 10.0), "packets"),
    (DoorScene("two_rooms", 0.66, 27.0), "scan2d"),            # was refused by the planner (all_blacklisted)
    (DoorScene("two_rooms", 0.68, 45.0, 0.025), "scan2d"),     # stalled nose-in 14 recoveries: now a lead-in
    (DoorScene("side_door", 0.66, 45.0), "scan2d"),            # was refused: a jamb corner's short ranges
    (DoorScene("side_door", 0.70, 27.0), "scan2d"),            # was 2 failed goals and 7 recoveries, then refused
    (DoorScene("side_door", 0.66, 27.0, 0.025), "scan2d"),     # was closed by the lattice pinch (all_blacklisted
                                                               # at 4.1 s; test_planning_passable_doors.py)
    (DoorScene("z_door", 0.70, 0.0), "scan2d"),                # he_e3fb5a6f's door: 12 recoveries, not through
                                                               # (the axis leant 21 degrees; opening_axis.py)
], ids=lambda v: v.name if isinstance(v, DoorScene) else v)
def test_the_robot_drives_through_a_door_it_fits(tmp_path, scene, sensor):
    result = drive(scene, tmp_path, sensor)
    assert result.collisions == 0
    assert through(scene, result), (result.termination, dict(result.runtime.autonomy.outcomes))
    assert result.curve[-1][1] >= 0.95, result.curve[-1]


@pytest.mark.parametrize("scene,sensor", [
    (DoorScene("side_door", 0.66, 0.0), "scan2d"),
    (DoorScene("side_door", 0.66, 10.0, 0.025), "scan2d"),
    (DoorScene("side_door", 0.66, 10.0), "packets"),
], ids=lambda v: v.name if isinstance(v, DoorScene) else v)
def test_off_a_corridor_the_robot_stops_on_the_door_axis_and_turns_before_it_drives_in(tmp_path, scene, sensor):
    """A 0.66 m door in a 1.0 m corridor's side wall. Without the door entry (control/entry.py) DWA began the
    90-degree turn 0.4 m before the door's axis and arrived 25 degrees askew, nose-in at a jamb: through after
    105 s and 12 recoveries at 0 degrees, never at 10 degrees / 2.5 cm (4 failed goals, 10 recoveries), after 73 s
    and 6 recoveries with ``packets``. Now the robot stops on the axis, turns in place and drives straight in:
    through within 45 s (13, 27 and 28 s when this was written), at most two recoveries."""
    result = drive(scene, tmp_path, sensor, max_sim_s=50.0)
    assert result.collisions == 0
    times = [t for t, x, y in result.trajectory[:, :3] if scene.far_side(x, y)]
    assert times and times[0] <= 45.0, (result.termination, result.runtime.autonomy.recoveries)
    assert result.runtime.autonomy.recoveries <= 2
    assert result.runtime.autonomy.entry.entries_done >= 1


@pytest.mark.parametrize("layout", ["two_rooms", "side_door", "corner_door", "z_door"])
@pytest.mark.parametrize("width_m", [0.60, 0.67, 0.80])
def test_the_door_is_exactly_as_wide_as_asked_in_the_truth(tmp_path, layout, width_m):
    """The effective width (free run across the door, to the occupied cells' edges) is the scene's width."""
    scene = DoorScene(layout, width_m, angle_deg=20.0, offset_m=0.013)
    truth = load_map(scene.write(tmp_path))
    free = truth.tri == FREE
    if layout != "side_door":            # the wall is at x in [4.1, 4.25]: its middle column
        line = free[:, truth.cell_of(4.17, 2.1)[1]]
    else:                                # the wall is at y in [1.1, 1.25]: its middle row
        line = free[truth.cell_of(4.0, 1.17)[0], :]
    assert np.count_nonzero(line) * TRUTH_RES_M == pytest.approx(width_m, abs=1e-9)


def test_the_start_is_turned_and_shifted_against_the_grid(tmp_path):
    a = load_map(DoorScene("two_rooms", 0.7).write(tmp_path)).start
    b = load_map(DoorScene("two_rooms", 0.7, angle_deg=45.0, offset_m=0.02).write(tmp_path)).start
    assert b[0] - a[0] == pytest.approx(0.02) and b[1] - a[1] == pytest.approx(0.02)
    assert b[2] - a[2] == pytest.approx(np.radians(45.0))


def test_the_sweep_covers_060_to_080_in_2_cm_steps():
    ws = widths_m()
    assert ws[0] == 0.60 and ws[-1] == 0.80 and len(ws) == 11
    assert np.allclose(np.diff(ws), 0.02)


@pytest.mark.parametrize("layout", ["two_rooms", "side_door"])
def test_observable_fraction_counts_exactly_the_doors_of_the_passable_width(tmp_path, layout):
    """One value (RobotGeometry.passable_width_m) says which openings count: a 0.66 m door opens the far room to
    the benchmark's ceiling, a 0.64 m one does not (the old inscribed + margin rule, 0.62 m, counted both)."""
    from drivers.sim.harness.observable import observable_fraction, passable_clearance_m, reachable_centres
    from runtime.robot import RobotGeometry
    clearance = passable_clearance_m(RobotGeometry(), 0.02)
    assert clearance == pytest.approx(0.33)
    far = {}
    for width_m in (0.64, 0.66):
        scene = DoorScene(layout, width_m, angle_deg=13.0, offset_m=0.017)
        truth = load_map(scene.write(tmp_path))
        reach = reachable_centres(truth, clearance)
        probe = (6.5, 2.1) if layout == "two_rooms" else (4.0, 3.0)
        far[width_m] = bool(reach[truth.cell_of(*probe)])
        if width_m == 0.64:
            old_rule = reachable_centres(truth, RobotGeometry().inscribed_radius_m + 0.02)
            assert old_rule[truth.cell_of(*probe)]
            assert observable_fraction(truth, clearance, 4.0) < 0.9
    assert far == {0.64: False, 0.66: True}


@pytest.mark.parametrize("cells,open_", [(13, False), (14, True)])
def test_on_a_5_cm_map_a_065_m_corridor_is_closed_to_the_ceiling_and_a_070_m_one_open(cells, open_):
    """dm_train_110_c12 has a room behind a 13-cell (0.65 m) corridor: measured between cell centres its middle
    cell was 0.35 m from the walls, so observable_fraction counted the room (0.999) though the robot is built for
    0.66 m, and frontier and nearest "missed" 95 % there. On half cells the clearance is the half width itself."""
    from drivers.sim.harness.observable import passable_clearance_m, reachable_centres
    from runtime.mapping.mapio import MapFile
    from runtime.robot import RobotGeometry
    tri = np.zeros((60, 80), np.uint8)                  # OCCUPIED
    tri[5:25, 5:75] = FREE                              # the start room (1.0 x 3.5 m)
    tri[25:40, 30:30 + cells] = FREE                    # the corridor up, `cells` wide
    tri[40:55, 20:60] = FREE                            # the room behind it
    truth = MapFile(tri, 0.05, (0.0, 0.0, 0.0), (1.0, 2.275, 0.0), None, None)
    reach = reachable_centres(truth, passable_clearance_m(RobotGeometry(), 0.02))
    assert reach[truth.cell_of(1.0, 2.275)]
    assert bool(reach[47, 40]) is open_


@pytest.mark.parametrize("scene", [
    DoorScene("corner_door", 0.70, 10.0),            # was 68.5 s and 6 recoveries (the axis 18 degrees off)
    DoorScene("corner_door", 0.70, 0.0, 0.025),      # was 45.6 s and 3 recoveries (a stop where it cannot turn)
], ids=lambda s: s.name)
def test_a_corner_door_is_driven_through_along_its_wall_with_at_most_two_recoveries(tmp_path, scene):
    """A door whose jamb is flush with the rooms' side wall (he_1605d751's top room): 0.35 m from that wall on the
    door's axis the robot can turn nowhere, so the lead-in is a long straight run along it and no entry stops the
    robot there (planning/lead_in.py)."""
    result = drive(scene, tmp_path, max_sim_s=60.0)
    assert result.collisions == 0
    times = [t for t, x, y in result.trajectory[:, :3] if scene.far_side(x, y)]
    assert times and times[0] <= 30.0, (result.termination, result.runtime.autonomy.recoveries)
    # 2 at 0 deg / 2.5 cm since the chosen rollout is checked at 1 cm (controller.py, ``_verified_best``): a
    # rollout its 5 cm samples passed touched the jamb between two of them, and was refused
    assert result.runtime.autonomy.recoveries <= 2


@pytest.mark.parametrize("scene", [
    DoorScene("corner_door", 0.70, 45.0, 0.025),     # without them: 15 recoveries, never through in 120 s
    DoorScene("corner_door", 0.70, 27.0),            # 65.3 s, 5 recoveries
    DoorScene("corner_door", 0.68, 0.0, 0.025),      # 69.3 s, 6 recoveries
], ids=lambda s: s.name)
def test_past_a_corner_door_gentle_arcs_leave_the_wall_without_a_recovery(tmp_path, scene):
    """Through a corner door the robot runs a few centimetres from the wall, and the grid's smallest turn
    (0.21 rad/s) swings its rear corner into it: it could only drive straight on, or stop. The fine omega samples
    (ControllerConfig.fine_omega_radps, 0.07 and 0.14 rad/s either side of the current turn rate) are the
    2-4 m radius arcs that leave the wall. The numbers beside each scene are with fine_omega_radps = ().

    Asserted past the door (from the robot's centre between the jambs on): with the turn leads (2026-12-25) the
    0.70 m door at 45 degrees / 2.5 cm takes one recovery before it, where plans with and without the turn point
    alternated while the robot stood on the axis (the door sweep counts those)."""
    result = drive(scene, tmp_path, max_sim_s=40.0)
    assert result.collisions == 0
    times = [t for t, x, y in result.trajectory[:, :3] if scene.far_side(x, y)]
    assert times and times[0] <= 30.0, (result.termination, result.runtime.autonomy.recoveries)
    inside = [t for t, x, y in result.trajectory[:, :3] if x >= 4.1]          # the door's near face
    recoveries = [e.stamp_s for e in result.runtime.events if e.source == "autonomy" and e.kind == "recovery"]
    assert len(recoveries) == result.runtime.autonomy.recoveries
    assert not [t for t in recoveries if t >= inside[0]], (inside[0], recoveries)


def test_a_door_is_not_refused_on_a_jamb_seen_only_from_behind(tmp_path):
    """side_door 0.66 m at 10 deg: the robot, turning below the door, saw the right jamb's inner face from
    behind; its cell, a square no return explained, cut the passage check's band three replans in a row and the
    door was refused for the run (4 goals failed at once, 8.7 s). The check now takes such a cell as its centre."""
    scene = DoorScene("side_door", 0.66, 10.0)
    result = drive(scene, tmp_path, max_sim_s=40.0)
    refusals = [e for e in result.runtime.events if e.kind == "gap_too_narrow"]
    assert result.collisions == 0 and not refusals
    assert through(scene, result), (result.termination, dict(result.runtime.autonomy.outcomes))
