"""Collisions found in closed loop (issue 12: "each collision found is a bug, fixed with a closed-loop regression
test of its scene"), each with the unit tests of what fixed it.

dm_train_img_1605_c10, ``frontier``, ``packets``: the robot drives along a wall block whose convex corner ends
beside its flank (~3 cm from the body). The corner lies inside the lidar's self-filter box (x +-0.36, y +-0.34 m:
~5 cm beyond the body), so no revolution returns it; the 5 cm grid cell holding its tip is free (the tip is a
sliver of it); its only evidence was the hit points of the last revolution that saw it, and those left the
20-revolution memory 2 s later. DWA then turned the flank into the corner (seed 3: 8 contacts, odometry drift
5.4 m, coverage 0.72; seed 6: 15 contacts; sending the command in the tick it is computed: seeds 1-3). Fixed in
mapping/hits.py: a point no later revolution could see (its position inside every later revolution's blind region)
is its position's last look, used whatever else its cell holds and kept beyond the ring while it stays blind.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from drivers.scout.protocol import StepOutput
from drivers.sim.harness.lockstep import LockstepSim, RunSpec
from drivers.sim.harness.runs import consistent, load_config
from runtime.control.footprint import ObstacleWindow, pose_collides
from runtime.mapping.hits import BlindRegion, HitMemory, HitMemoryConfig, HitPoints
from runtime.mapping.snapshot import FREE, GridGeometry, MapSnapshot

MAP = Path(__file__).resolve().parents[1] / "drivers" / "sim" / "maps" / "dm_train_img_1605_c10.yaml"
BOX = BlindRegion((-0.36, 0.36), (-0.34, 0.34), 0.3, 0.306, 0.29)


class SameTickSim(LockstepSim):
    """The runtime's stepped driver sends the command in the step that computed it (the robot's threaded driver
    sends it 0-20 ms later; the lock-step default, one tick later): the start-of-step ``send_due`` is deferred to
    the end of the step, and what it returns reaches the runtime at the next one."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        driver = self.runtime.driver
        send, pending = driver.send_due, [StepOutput()]

        def deferred(now: float) -> StepOutput:
            out, pending[0] = pending[0], StepOutput()
            return out
        driver.send_due = deferred
        step = self.runtime.step

        def step_then_send(now: float) -> None:
            step(now)
            pending[0].extend(send(now))
        self.runtime.step = step_then_send


def _run(seed: int, sim_cls=LockstepSim, max_sim_s: float = 7200.0):
    settings, sim = consistent(*load_config(None), "packets")
    spec = RunSpec(map_yaml=MAP, explorer="frontier", seed=seed, max_sim_s=max_sim_s)
    return sim_cls(spec, settings, sim).run()


def test_packets_seed3_passes_the_blind_corner_without_contact():
    """The whole run (first contact at 6.3 s; a second corner of the same kind is passed at ~24 s): no contact,
    no drift, the map covered."""
    result = _run(3)
    assert result.world.collisions == [] and result.collisions == 0
    assert result.odometry_drift_m < 0.05
    assert result.curve[-1][1] >= 0.95


def test_same_tick_command_seed1_passes_the_blind_corner_without_contact():
    """A command 10-20 ms earlier reached the corner the expired points no longer held (first contact 6.0 s)."""
    result = _run(1, SameTickSim, max_sim_s=15.0)
    assert result.world.collisions == [] and result.collisions == 0


# ---------------------------------------------------------------- the hit memory's blind region
def _wall_scan(memory: HitMemory, pose: tuple[float, float, float], wall_y: float = -0.33) -> None:
    """A revolution from ``pose`` of a wall along y = wall_y (x in [-1, 1]), as the lidar returns it: every point
    outside the pose's blind region."""
    x = np.linspace(-1.0, 1.0, 401)
    y = np.full_like(x, wall_y)
    seen = ~BOX.contains(x, y, *pose)
    ox, oy = np.full(seen.sum(), pose[0]), np.full(seen.sum(), pose[1])
    heading = np.arctan2(y[seen] - oy, x[seen] - ox)
    ranges = np.hypot(x[seen] - ox, y[seen] - oy)
    memory.add(ox, oy, heading, ranges, np.ones(len(ranges), bool), np.array([pose]), BOX)


def test_a_point_no_later_revolution_could_see_outlives_the_ring():
    memory = HitMemory(HitMemoryConfig(memory_revolutions=3, median_beams=1))
    _wall_scan(memory, (1.0, 0.0, 0.0))                   # from 1 m along: the wall beside x = 0 is seen
    for _ in range(10):                                   # beside it now: x in [-0.36, 0.36] is blind
        _wall_scan(memory, (0.0, 0.0, 0.0))
    pts = memory.points(0.0, 0.0)
    first = pts.rev == 0
    assert first.any() and memory.held == int(first.sum())
    assert np.all(np.abs(pts.xy_m[first, 0]) <= 0.36 + 1e-9)      # only what stayed blind is held ...
    assert pts.last_look[first].all()                               # ... as its position's last look
    _wall_scan(memory, (1.5, 0.0, 0.0))                   # moved on: the lidar sees there again
    assert memory.held == 0 and not (memory.points(0.0, 0.0).rev == 0).any()


def test_a_blind_point_inside_the_body_is_not_held():
    memory = HitMemory(HitMemoryConfig(memory_revolutions=2, median_beams=1))
    _wall_scan(memory, (1.0, 0.0, 0.0), wall_y=-0.2)      # a wall where the body will stand (an obstacle gone)
    for _ in range(4):
        _wall_scan(memory, (0.0, 0.0, 0.0), wall_y=-0.2)
    pts = memory.points(0.0, 0.0)
    held = pts.xy_m[pts.rev == 0]
    assert memory.held == len(held) > 0                              # beside the body, in the box: held
    assert np.all((np.abs(held[:, 0]) >= 0.306) & (np.abs(held[:, 0]) <= 0.36 + 1e-9))   # under it: not


def test_the_window_uses_a_last_look_whatever_newer_points_its_cell_holds():
    """A cell with a blind corner's point (rev 0, last look) and newer points elsewhere in it (rev 5): both."""
    geo = GridGeometry(resolution_m=0.05, origin_x_m=-2.0, origin_y_m=-2.0, width=80, height=80)
    tri = np.full((80, 80), FREE, np.uint8)
    xy = np.array([[0.101, -0.305], [0.140, -0.345]])    # one cell; the first inside the padded body
    for last, n in ((np.array([True, True]), 2), (np.array([False, True]), 1)):
        hits = HitPoints(xy, xy, np.array([0, 5]), last)
        snap = MapSnapshot(stamp_s=0.0, geometry=geo, tri=tri, logodds=np.zeros((80, 80), np.float32),
                           lethal=np.zeros((80, 80), bool), cost=np.zeros((80, 80), np.uint8),
                           reach_m=np.zeros((80, 80), np.float32), robot_xy_m=(0.0, 0.0), robot_yaw_rad=0.0,
                           hits=hits)
        window = ObstacleWindow.around(snap, 0.0, 0.0, 1.0)
        assert len(window.point_uv) == n
        assert pose_collides(window, 0.0, 0.0, 0.0, 0.306 + 0.02, 0.29 + 0.02) == (n == 2)


@pytest.mark.parametrize("yaw", [0.0, 0.4, -2.9])
def test_blind_region_is_the_box_and_the_disk_in_the_body_frame(yaw):
    c, s = math.cos(yaw), math.sin(yaw)
    def at(u, v):
        return np.array([1.0 + c * u - s * v]), np.array([2.0 + s * u + c * v])
    assert BOX.contains(*at(0.35, 0.33), 1.0, 2.0, yaw)[0]
    assert not BOX.contains(*at(0.37, 0.0), 1.0, 2.0, yaw)[0]
    assert not BOX.contains(*at(0.0, 0.35), 1.0, 2.0, yaw)[0]
    assert BlindRegion(None, None, 0.3).contains(*at(0.2, 0.2), 1.0, 2.0, yaw)[0]
    assert not BlindRegion(None, None, 0.3).contains(*at(0.0, 0.33), 1.0, 2.0, yaw)[0]
