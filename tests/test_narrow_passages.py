"""Closed loop (lock-step, scan2d) through a door a little wider than the robot, in a wall rotated against the odom
grid: the map must put the jambs where they are (no noise-thickened walls), reach and A* must agree that the
door is open (its passable cells join only diagonally), and the robot must drive through without touching."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from drivers.sim.harness.lockstep import LockstepSim, RunSpec
from drivers.sim.sim_config import SimSensorConfig
from runtime.mapping.mapio import FREE, OCCUPIED, save_map
from runtime.settings import Settings

RES = 0.05


def two_rooms_with_a_door(tmp_path: Path, door_cells: int, start_yaw: float) -> Path:
    """Two 4 m rooms joined by a door ``door_cells`` wide in a 0.15 m wall at x = 4.5 m. The odom grid is the start
    pose's, so ``start_yaw`` rotates every wall against it."""
    img = np.full((100, 260), OCCUPIED, np.uint8)           # row 0 at the top
    img[10:90, 10:90] = FREE
    img[10:90, 93:250] = FREE
    top = 50 - door_cells // 2
    img[top:top + door_cells, 90:93] = FREE
    return save_map(tmp_path / f"door_{door_cells}.yaml", img, RES, extra={"start": [2.0, 2.5, start_yaw]})


@pytest.mark.parametrize("start_yaw", [0.5, 2.57])
def test_a_075_m_door_rotated_against_the_grid_is_driven_through(tmp_path, start_yaw):
    # 0.75 m is 17 cm wider than the robot. Before hits were marked past the return and reach/A* shared one
    # connectivity rule, the jambs came out a cell thick too many and the door stayed shut (6 failed goals, the far
    # room never entered); 0.80 m was the narrowest door that worked.
    yaml = two_rooms_with_a_door(tmp_path, 15, start_yaw)
    spec = RunSpec(map_yaml=yaml, explorer="frontier", seed=3, max_sim_s=120.0)
    result = LockstepSim(spec, Settings(), SimSensorConfig(sensor="scan2d")).run()
    assert result.collisions == 0
    assert result.trajectory[:, 1].max() > 6.0                  # well inside the far room (the door is at 4.5 m)
    assert result.curve[-1][1] >= 0.95, result.curve[-1]
