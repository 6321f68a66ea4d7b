"""Closed loop (lock-step simulator, scan2d): the robot starts nosed into a corner inside its padding, gets out
without touching anything, and explores three rooms joined by doors: coverage, zero collisions, no goal failed
because the robot was boxed in or stalled."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from drivers.sim.harness.lockstep import LockstepSim, RunSpec
from drivers.sim.sim_config import SimSensorConfig
from drivers.sim.world import World
from runtime.mapping.mapio import FREE, OCCUPIED, save_map
from runtime.settings import Settings

RES = 0.05
DEMO_MAP = Path(__file__).resolve().parents[1] / "drivers" / "sim" / "maps" / "dm_train_img_1605_c10.yaml"


def three_rooms(tmp_path: Path) -> Path:
    """14 x 6 m: free x in [1, 13], y in [1, 5], walls at x = 6 (a 1 m door at the top) and x = 10 (a door at
    the bottom), so the far rooms are seen only by driving through both doors. The robot starts in the
    bottom-left corner, nosed into it, 1 cm from both walls (inside the 2 cm padding)."""
    h, w = 120, 280
    img = np.full((h, w), OCCUPIED, np.uint8)            # row 0 at the top

    def rows(y0, y1):
        return slice(h - int(round(y1 / RES)), h - int(round(y0 / RES)))

    def cols(x0, x1):
        return slice(int(round(x0 / RES)), int(round(x1 / RES)))

    img[rows(1.0, 5.0), cols(1.0, 13.0)] = FREE
    img[rows(1.0, 4.0), cols(5.9, 6.1)] = OCCUPIED
    img[rows(2.0, 5.0), cols(9.9, 10.1)] = OCCUPIED
    yaw = -3 * math.pi / 4
    # on the corner's diagonal: the rectangle's nearest corner 1 cm from each wall
    reach = 0.306 * abs(math.cos(yaw)) + 0.29 * abs(math.sin(yaw)) + 0.01
    return save_map(tmp_path / "three_rooms.yaml", img, RES, extra={"start": [1.0 + reach, 1.0 + reach, yaw]})


def run(yaml: Path, max_sim_s: float):
    spec = RunSpec(map_yaml=yaml, explorer="frontier", seed=3, max_sim_s=max_sim_s)
    return LockstepSim(spec, Settings(), SimSensorConfig(sensor="scan2d")).run()


def test_starting_inside_the_padding_in_a_corner_it_gets_out_and_explores(tmp_path):
    yaml = three_rooms(tmp_path)
    world = World.from_yaml(yaml)
    x, y, yaw = world.start
    assert not world.collides(x, y, yaw)
    robot = world.robot
    # the start really is inside the padding: 2 cm more on each side touches the walls
    padded = World(world.truth, robot=type(robot)(length_m=robot.length_m + 0.04, width_m=robot.width_m + 0.04),
                   start=(3.0, 3.0, 0.0))
    assert padded.collides(x, y, yaw)
    result = run(yaml, 150.0)
    kinds = [e.kind for e in result.runtime.events]
    assert result.collisions == 0
    assert result.curve[-1][1] >= 0.95, result.curve[-1]
    assert result.termination in ("no_frontier", "coverage")                # the explorer's own Done
    assert "goal_blocked" not in kinds and "goal_stalled" not in kinds
    assert result.runtime.autonomy.outcomes["failed"] == 0
    # it left the corner: the first metre took well under the old controller's 40 blocked cycles + blacklisting
    xy = result.trajectory[:, 1:3]
    t_out = result.trajectory[np.argmax(np.hypot(xy[:, 0] - x, xy[:, 1] - y) > 0.5), 0]
    assert 0.0 < t_out < 15.0


@pytest.mark.slow
def test_bundled_demo_map_is_explored_without_touching():
    result = run(DEMO_MAP, 600.0)
    assert result.collisions == 0
    assert result.curve[-1][1] >= 0.9
    assert result.termination != "budget"
