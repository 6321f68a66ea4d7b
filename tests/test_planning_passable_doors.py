"""``robot.passable_width_m`` (0.66 m) on the 5 cm grid: a door that wide is open to the planner at 0-33 degrees
to the grid and any sub-cell offset, even where every cell holding any of the wall is occupied (the strictest
marking); and the lethal radius that opens them opens no door narrower than the padded body (0.62 m) that the
old radius kept closed (issue 12: "A*, the reachability field and the goal adapter never promise an opening the
controller refuses, nor refuse one it can pass").

The old radius, half a cell diagonal off half the width (0.2946 m), closed such doors from 18 degrees on: the best
8-connected path's cells lie 0.2915 m from the occupied centres there. The door sweep met it at 27 degrees (a side
door given up in 5 s, ``all_blacklisted``).
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from runtime.mapping.config import MappingConfig
from runtime.mapping.inflation import (MAX_RAMP_COST, InflationRadii, PlanningLayers, obstacle_distance_m,
                                      passable_lethal_m)
from runtime.mapping.layers import snapshot_from_tri
from runtime.mapping.snapshot import FREE, OCCUPIED, GridGeometry
from runtime.planning import NoPathFound, PlannerConfig, plan
from runtime.robot import RobotGeometry

RES = 0.05
N = 60                                  # a 3 m square, the door's middle at (1.5, 1.5)
OFFSETS = [(ox, oy) for ox in (0.0, 0.0125, 0.025, 0.0375) for oy in (0.0, 0.0125, 0.025, 0.0375)]
EXACT = MappingConfig(reach_coarsen=1)


def door_grid(width_m: float, angle_deg: float, ox: float, oy: float, thick_m: float = 0.15) -> np.ndarray:
    """The tri-state grid of a straight wall through the middle with a door ``width_m`` wide, at ``angle_deg`` to
    the grid, shifted by (ox, oy): a cell is occupied where any of its 10 x 10 samples lies in the wall."""
    sub = 10
    a = math.radians(angle_deg)
    u = (np.arange(N * sub) + 0.5) * (RES / sub)
    x, y = np.meshgrid(u + ox - 1.5, u + oy - 1.5)
    across = x * math.cos(a) + y * math.sin(a)
    along = -x * math.sin(a) + y * math.cos(a)
    wall = (np.abs(across) < thick_m / 2) & (np.abs(along) > width_m / 2)
    occupied = wall.reshape(N, sub, N, sub).any(axis=(1, 3))
    return np.where(occupied, OCCUPIED, FREE).astype(np.uint8)


def sides(angle_deg: float) -> tuple[tuple[float, float], tuple[float, float]]:
    """A point 0.8 m before the door and one 0.8 m beyond it, along its axis (grid metres)."""
    a = math.radians(angle_deg)
    c, s = math.cos(a), math.sin(a)
    return (1.5 - 0.8 * c, 1.5 - 0.8 * s), (1.5 + 0.8 * c, 1.5 + 0.8 * s)


def is_open(width_m: float, angle_deg: float, ox: float, oy: float, lethal_m: float | None = None) -> bool:
    """Reachability from before the door to beyond it; ``lethal_m`` replaces the lethal radius the default robot
    gets from its passable width (a robot without one, whose inscribed radius + margin is ``lethal_m``)."""
    before, beyond = sides(angle_deg)
    robot, config = RobotGeometry(), EXACT
    if lethal_m is not None:
        robot = RobotGeometry(passable_width_m=0.0)
        config = MappingConfig(reach_coarsen=1, inflation_margin_m=lethal_m - robot.inscribed_radius_m)
    snap = snapshot_from_tri(door_grid(width_m, angle_deg, ox, oy), GridGeometry(RES, 0.0, 0.0, N, N), before, 0.0,
                             robot, config)
    return bool(np.isfinite(snap.reach_m[snap.geometry.cell_of(*beyond)]))


OLD_LETHAL_M = 0.33 - RES * math.sqrt(0.5)     # half the passable width less half a cell diagonal: 0.2946 m


def test_the_lethal_radius_on_5_cm_cells():
    assert passable_lethal_m(0.66, RES) == pytest.approx(0.285)
    radii = InflationRadii.of(RobotGeometry(), 0.02, 0.0, RES)
    assert radii.lethal_m == pytest.approx(0.285) and radii.ramp_from_m == pytest.approx(OLD_LETHAL_M)


def test_outside_the_old_radius_every_cell_costs_what_it_did_and_the_pinch_band_costs_the_top():
    """A* must not hug walls or cut corners closer than with the old radius: the ramp still falls from it."""
    rng = np.random.default_rng(5)
    tri = np.full((80, 80), FREE, np.uint8)
    tri[rng.random(tri.shape) < 0.004] = OCCUPIED
    tri[40, 10:70] = OCCUPIED
    new = PlanningLayers(tri, RES, InflationRadii.of(RobotGeometry(), 0.02, 0.0, RES))
    old_robot = RobotGeometry(passable_width_m=0.0)
    old = PlanningLayers(tri, RES, InflationRadii.of(old_robot, OLD_LETHAL_M - old_robot.inscribed_radius_m))
    d = obstacle_distance_m(tri, RES)
    outside = d > OLD_LETHAL_M + 1e-6
    band = (d > 0.285) & ~outside
    assert band.sum() > 50 and outside.sum() > 1000
    assert np.array_equal(new.cost[outside], old.cost[outside])
    assert np.array_equal(new.lethal[outside], old.lethal[outside])
    assert (new.cost[band] == MAX_RAMP_COST).all() and not new.lethal[band].any() and old.lethal[band].all()


@pytest.mark.parametrize("angle_deg", [0.0, 9.0, 18.0, 21.0, 27.0, 33.0])
def test_every_door_of_the_passable_width_is_open_to_the_planner(angle_deg):
    before, beyond = sides(angle_deg)
    for ox, oy in OFFSETS:
        tri = door_grid(0.66, angle_deg, ox, oy)
        snap = snapshot_from_tri(tri, GridGeometry(RES, 0.0, 0.0, N, N), before, 0.0, None, EXACT)
        assert np.isfinite(snap.reach_m[snap.geometry.cell_of(*beyond)]), (angle_deg, ox, oy)
        path = plan(snap, before, beyond, PlannerConfig())
        assert np.hypot(*(path.xy_m[-1] - np.asarray(beyond))) < 0.05


def test_the_old_radius_closed_them_from_18_degrees():
    closed = [(a, ox, oy) for a in (18.0, 27.0, 33.0) for ox, oy in OFFSETS
              if not is_open(0.66, a, ox, oy, OLD_LETHAL_M)]
    assert len(closed) >= 3                             # the bug this radius fixes
    assert all(is_open(0.66, 9.0, ox, oy, OLD_LETHAL_M) for ox, oy in OFFSETS)


@pytest.mark.parametrize("width_m", [0.56, 0.58, 0.60])
def test_no_door_under_the_padded_body_opens_that_the_old_radius_kept_closed(width_m):
    """Lowering the radius must not hand the passage check more doors to refuse: 0.56-0.60 m doors at 0-45
    degrees and 8 offsets are open with 0.285 m exactly where they were open with 0.2946 m."""
    for angle_deg in range(0, 46, 3):
        for ox, oy in OFFSETS[::2]:
            new = is_open(width_m, angle_deg, ox, oy)
            old = is_open(width_m, angle_deg, ox, oy, OLD_LETHAL_M)
            assert new == old, (width_m, angle_deg, ox, oy, old)


def test_a_door_well_under_the_body_stays_closed():
    """0.50 m (the body is 0.58 m): closed at every angle and offset, and A* says so."""
    for angle_deg in (0.0, 9.0, 18.0, 27.0, 36.0, 45.0):
        for ox, oy in OFFSETS[::5]:
            assert not is_open(0.50, angle_deg, ox, oy), (angle_deg, ox, oy)
    before, beyond = sides(27.0)
    snap = snapshot_from_tri(door_grid(0.50, 27.0, 0.0, 0.0), GridGeometry(RES, 0.0, 0.0, N, N), before, 0.0, None,
                             EXACT)
    with pytest.raises(NoPathFound):
        plan(snap, before, beyond, PlannerConfig())
