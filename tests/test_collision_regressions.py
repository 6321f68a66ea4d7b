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

dm_train_img_2450, ``nearest``, ``scan2d``, seed 7: at 67.4 s the robot, at 0.8 m/s, passes a convex wall corner
0.5 m ahead and to its right. The window's points of the corner's tip had failed the outlier test (a point counts
where 5 points of other revolutions lie in front of it along its beam: a beam at a tip has surface on one side
only, so fewer), and the cell kept only the points that passed, the nearest 2.7 cm from the tip along its face.
Every rollout cleared that; the next revolution's tip points passed, and then none did, braking included: the
base, at 2 m/s^2, ran its front corner onto the tip (5 contacts, odometry drift 1.1 m). Fixed in
control/window_build.py: a point that fails the test is dropped only where a passing point lies behind it along
its beam (``_shadowed``: the surface its beam met is farther), not merely because another point of its cell passed.

dm_train_img_1605_c10, ``frontier``, ``scan2d``, seed 7 (reached once exploration went on to the free-cell base):
at 49.1 s, 5 cm from a wall face, one return 5.4 cm short of the face lay 1 cm inside the body's own side (its cell
occupied in the grid, so it stayed). The padding ladder, never letting the robot deeper than it is, then checked
every rollout 2 cm inside the rectangle, and the body's corner swung onto the wall's tip at 0.6 m/s (2 contacts).
Fixed in control/controller.py + footprint.py: returns more than 1 cm inside the body at the window's pose are no
obstacle (the robot cannot stand in a wall it does not touch); they still explain their cells.

dm_train_img_3064_s80, ``frontier``, ``scan2d``, seed 7 (found with the fine omega samples, 3bd9d4e): at 78.7 s
the pose touched at zero padding, so the rollouts were checked on a body shrunk 1 cm; DWA accelerated out along
the wall to 0.7 m/s at 1.0 rad/s and the body's corner swung onto it at 79.1 s (5 contacts, odometry drift
1.3 m, coverage 0.875). Fixed in control/controller.py: there, targets moving the footprint faster than
``inside_padding_speed_mps`` (0.3 m/s) are vetoed (``too_fast_inside_padding``).

he_448e9d32c2ac7a1cc43be3ef963b73e8, ``frontier``, ``scan2d``, seed 7 (found on 0d990bb): driving along a wall at
0.5 m/s, the pose touched at 1 cm padding from 75.5 s, so the rollouts were checked with no margin; at 76.2 s DWA
turned in at 0.6 m/s, 0.4 rad/s and the body met the wall (4 contacts). With truth localization there is none: the
odometry was 1.1 cm and 4 mrad off. Fixed in control/config.py: the speed rule holds below ``slow_padding_m``
(0.01 m), not only below zero.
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
CORNER_MAP = Path(__file__).resolve().parent / "fixtures" / "maps" / "dm_train_img_2450.yaml"
WALL_MAP = Path(__file__).resolve().parent / "fixtures" / "maps" / "dm_train_img_3064_s80.yaml"
ALONG_MAP = Path(__file__).resolve().parent / "fixtures" / "maps" / "he_448e9d32c2ac7a1cc43be3ef963b73e8.yaml"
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


# ---------------------------------------------------------------- a convex corner's tip (dm_train_img_2450)
def scan2d_seed7(map_yaml: Path, explorer: str, max_sim_s: float):
    """A closed-loop run as the bench found the contact (scan2d, seed 7, lock-step), up to a little after it."""
    settings, sim = consistent(*load_config(None), "scan2d")
    spec = RunSpec(map_yaml=map_yaml, explorer=explorer, seed=7, max_sim_s=max_sim_s)
    return LockstepSim(spec, settings, sim).run()


def test_nearest_scan2d_seed7_passes_the_convex_corner_without_contact():
    """First contact was at 67.8 s (0.8 m/s towards the corner until 67.5 s)."""
    result = scan2d_seed7(CORNER_MAP, "nearest", 75.0)
    assert result.world.collisions == [] and result.collisions == 0
    assert result.odometry_drift_m < 0.05


def _corner_hits(rng, revs=6, sigma=0.01):
    """The bottom face (y = 1.0, x from 1.0 to 1.5) of a wall block whose convex corner is (1.0, 1.0), seen from
    (0.95, 0.45), ranges noisy along each beam: (xy, mark, rev, sensor). Only the newest of ``revs`` revolutions
    sees the tip; the older ones see the face from x = 1.02 on (what a robot closing in at 0.8 m/s gets: the
    tip's first returns, with nothing of earlier revolutions in front of them along their beams)."""
    sensor = np.array([0.95, 0.45])
    xy, mark, rev = [], [], []
    for r in range(revs):
        xs = np.arange(1.0005 if r == revs - 1 else 1.0205, 1.5, 0.005)
        face = np.column_stack((xs, np.full_like(xs, 1.0)))
        u = face - sensor
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        p = face + u * rng.normal(0.0, sigma, (xs.size, 1))
        xy.append(p)
        mark.append(p + 0.03 * u)
        rev.append(np.full(xs.size, r))
    return np.vstack(xy), np.vstack(mark), np.concatenate(rev), sensor


def test_the_window_keeps_a_convex_corners_tip_but_drops_a_point_short_of_the_face():
    from dataclasses import replace
    import sys
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from test_control_footprint import snapshot_of
    from runtime.mapping.snapshot import OCCUPIED
    rng = np.random.default_rng(7)
    tri = np.full((40, 40), FREE, np.uint8)
    tri[20:, 20:] = OCCUPIED                                  # the block: x >= 1.0, y >= 1.0
    xy, mark, rev, sensor = _corner_hits(rng)
    beam = np.array([1.25, 1.0]) - sensor
    beam /= np.linalg.norm(beam)
    short = np.array([1.25, 1.0]) - 0.045 * beam              # 4.5 cm short of the face, newest revolution
    xy = np.vstack((xy, short))
    mark = np.vstack((mark, short + 0.03 * beam))
    rev = np.concatenate((rev, [rev.max()]))
    hits = HitPoints(xy, mark, rev, np.zeros(rev.size, bool), support_m=0.015, support_points=5)
    window = ObstacleWindow.around(replace(snapshot_of(tri), hits=hits), 1.0, 0.8, 0.6)
    pts = np.column_stack((window.origin_x_m + window.point_uv[:, 0] * window.resolution_m,
                           window.origin_y_m + window.point_uv[:, 1] * window.resolution_m))
    tip = pts[(pts[:, 0] < 1.05) & (pts[:, 1] > 0.95)]
    assert tip.size and tip[:, 0].min() < 1.008               # the tip stays where the returns put it
    assert not np.any(np.all(np.isclose(pts, short), axis=1))  # a point short of the face is still dropped
    # A footprint whose corner reaches 1.5 cm past the tip along the face and 1.5 cm into it touches it.
    assert pose_collides(window, 1.0 - 0.306 + 0.015, 1.0 - 0.29 + 0.015, 0.0, 0.306, 0.29)


# ---------------------------------------------------------------- a return inside the body (dm_train_img_1605_c10)
def test_frontier_scan2d_seed7_is_not_led_onto_a_wall_tip_by_a_return_inside_the_body():
    """First contact was at 49.6 s."""
    result = scan2d_seed7(MAP, "frontier", 60.0)
    assert result.world.collisions == [] and result.collisions == 0


def test_a_return_inside_the_body_is_no_obstacle_but_one_at_its_edge_is():
    from dataclasses import replace
    import sys
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from test_control_footprint import snapshot_of
    tri = np.full((40, 40), FREE, np.uint8)
    inside, edge = np.array([0.98, 0.75]), np.array([1.0, 1.295])      # robot at (1, 1), yaw 0: |y| < 0.29
    xy = np.vstack((inside, edge))
    hits = HitPoints(xy, xy + [0.0, 0.03], np.array([0, 0]), np.zeros(2, bool))
    snap = replace(snapshot_of(tri), hits=hits)
    body = (0.306 - 0.01, 0.29 - 0.01, 0.0)
    window = ObstacleWindow.around(snap, 1.0, 1.0, 0.8, body=body)
    assert not pose_collides(window, 1.0, 1.0, 0.0, 0.306, 0.29)          # the one inside is gone ...
    assert pose_collides(window, 1.0, 1.0, 0.0, 0.306, 0.31)              # ... the one 0.5 cm past the side stays
    plain = ObstacleWindow.around(snap, 1.0, 1.0, 0.8)
    assert pose_collides(plain, 1.0, 1.0, 0.0, 0.306, 0.29)               # without the body it is an obstacle


# ---------------------------------------------------------------- out of a wall's padding (dm_train_img_3064_s80)
def test_frontier_scan2d_seed7_leaves_a_walls_padding_slowly_and_without_contact():
    """First contact was at 79.1 s, 0.4 s after the pose touched at zero padding."""
    result = scan2d_seed7(WALL_MAP, "frontier", 90.0)
    assert result.world.collisions == [] and result.collisions == 0
    assert result.odometry_drift_m < 0.05


# ---------------------------------------------------------------- along a wall with no margin (he_448e9d32)
def test_frontier_scan2d_seed7_drives_along_a_wall_at_no_margin_slowly_and_without_contact():
    """First contact was at 76.2 s, 0.7 s after the pose touched at 1 cm padding, at 0.6 m/s."""
    result = scan2d_seed7(ALONG_MAP, "frontier", 85.0)
    assert result.world.collisions == [] and result.collisions == 0
    assert result.odometry_drift_m < 0.05
