"""The simulated base against a wall: the contact stops it, and whether its odometers count the refused wheel turns
is ``[sim.world] contact_odometry`` ("count", the default: the wheels spin on the floor and the odometry drifts;
"hold": they stall with the body). The real driver stage decodes the base's CAN frames, as on the robot."""
from __future__ import annotations

import numpy as np
import pytest

from drivers.sim.scout_base import SimBaseConfig
from drivers.sim.sim_config import SimSensorConfig, WorldConfig
from drivers.sim.world import World
from runtime.config import ConfigError, from_dict
from runtime.mapping.mapio import FREE, OCCUPIED, MapFile
from test_scout_sim import DT, LockStep

WALL_X_M = 2.0


def walled_world() -> World:
    """A 4 x 2 m free box at 5 cm, a wall from x = 2.0 m on; the robot starts at x = 1.0 facing it."""
    tri = np.full((40, 80), FREE, np.uint8)
    tri[:, 40:] = OCCUPIED
    tri[0, :] = tri[-1, :] = OCCUPIED
    return World(MapFile(tri, 0.05, (0.0, 0.0, 0.0), (1.0, 1.0, 0.0)))


def drive_into_the_wall(contact_odometry: str, seconds: float = 6.0, command=(0.3, 0.0), then=None):
    """The driver commands ``command`` for ``seconds`` (then ``then`` = (seconds, command), if given); each tick
    the world takes or refuses the base's move."""
    world = walled_world()
    r = LockStep(SimBaseConfig(contact_odometry=contact_odometry))
    r.sim.set_pose(*world.start)
    r.run(seconds=0.5)                                      # the driver brings the base into CAN mode
    start_odo = r.stage.odometry.pose
    contacts, truth_x = 0, []
    phases = [(seconds, command)] + ([then] if then is not None else [])
    steps = [cmd for secs, cmd in phases for _ in range(int(secs / DT))]
    for command in steps:
        r.t = round(r.t + DT, 9)
        r.sim.step(DT, r.t)
        if not world.try_move(r.t, *r.sim.pose):
            r.sim.refuse_move(*world.pose)
            contacts += 1
        r.stage.set_command(*command, r.t)
        r.events += r.stepper.step(r.t).events
        truth_x.append(world.pose[0])
    odo = r.stage.odometry.pose
    r.close()
    return world, r, contacts, np.array(truth_x), odo.x_m - start_odo.x_m


@pytest.mark.parametrize("mode", ["count", "hold"])
def test_the_contact_stops_the_base_at_the_wall(mode):
    world, r, contacts, truth_x, _ = drive_into_the_wall(mode)
    half_length = 0.5 * world.robot.length_m
    assert contacts > 100                                   # it pushed against the wall for seconds
    assert truth_x.max() <= WALL_X_M - half_length + 1e-9  # never into it
    assert not world.collides(*world.pose)
    assert r.sim.pose[0] == world.pose[0]                   # the base's body is where the world left it
    assert abs(r.sim.velocity[0]) < 0.02                    # stopped (it restarts from rest each tick)


def test_count_the_odometers_run_on_against_the_wall_and_the_odometry_drifts():
    world, r, _, truth_x, odo_dx = drive_into_the_wall("count")
    true_dx = truth_x[-1] - world.start[0]
    assert odo_dx > true_dx + 0.02, (odo_dx, true_dx)      # about 1 cm per second of pushing, counted


def test_hold_the_odometers_stall_with_the_body_and_the_odometry_stays_true():
    world, r, _, truth_x, odo_dx = drive_into_the_wall("hold")
    true_dx = truth_x[-1] - world.start[0]
    assert odo_dx == pytest.approx(true_dx, abs=0.005), (odo_dx, true_dx)


@pytest.mark.parametrize("mode", ["count", "hold"])
def test_contact_is_not_a_latch_the_base_backs_off_the_wall(mode):
    world, r, contacts, truth_x, _ = drive_into_the_wall(mode, seconds=4.0, then=(4.0, (-0.2, 0.0)))
    assert contacts > 50
    assert truth_x[-1] < WALL_X_M - 0.5 * world.robot.length_m - 0.5      # backed 0.5 m and more off it


def test_contact_odometry_is_a_sim_world_setting_and_is_validated():
    sim = from_dict(SimSensorConfig, {"world": {"contact_odometry": "hold"}}, "sim")
    assert sim.world.contact_odometry == "hold" and WorldConfig().contact_odometry == "count"
    with pytest.raises((ConfigError, ValueError)):
        from_dict(SimSensorConfig, {"world": {"contact_odometry": "slide"}}, "sim")
    with pytest.raises(ValueError):
        SimBaseConfig(contact_odometry="slide")
