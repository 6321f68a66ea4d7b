"""A wall the lidar's self filter cuts (issue 12, ``packets`` collisions), and the unit tests of what fixed it.

dm_train_img_37_s140, ``frontier``, ``packets``, seed 7 (found in the 40-map packets sweep, c522647): at 50.8 s the
robot, turning out of a convex wall corner at 0.1 m/s and 0.3 rad/s with 1-2 cm of padding, put its rear corner
onto the corner's tip (1 contact; the odometry, counting the wheels' turns against the wall, then drifted 15 m).
The odometry was 2 mm and 10 mrad off at the contact: not the cause. Measured over the run (``out``-side script:
the largest padding the true footprint clears against the truth cells, and the controller's own answer on its
window), the window put the walls near the robot 10 mm (median) to 18 mm farther than they were in ``packets``,
2 mm nearer in ``scan2d``. The cause: the driver's self filter drops the returns inside its box (the body + ~5 cm),
so a wall within a few cm of the box's edge reached the projection with only its far noise (sigma 1.5 cm), and each
bin's mean lay 1-2 cm behind the wall (20 mm measured 4 cm beside the body). Fixed in mapping/projection.py: a
bin whose nearest return lies within ``cut_window_m`` (3 cm) of where its rays leave the box or the minimum range
is unknown; and in mapping/hits.py: a kept point whose bearing falls in an unknown bin was not seen by that scan,
so the last clean look at the wall is held while the robot stands beside it. After: window minus truth, median
+0.6 mm, max +4.6 mm over the same 80 s; the run has no contact.

dm_train_img_2584_c10 and dm_train_img_3387, ``rrt``, ``packets``, seed 7 (found by the packets sweep on that fix,
122ed33; 5 and 4 contacts): a convex corner's tip 3 mm outside the self box beside the flank. Its bins had no
return at all (the driver's filter dropped the wall's returns inside the box, the wall blocked the floor beyond),
so the projection called them "no return": the grid cleared through the wall, and the hit memory counted the
tip's held points as seen again; they left the ring 2 s later, and DWA turned the flank onto the tip. Fixed in
mapping/projection.py: a bin without returns is "no return" only where the floor answered in it
(``no_return_needs_floor``); else unknown. Both runs: 0 contacts.

he_06bc431757c382d508e2559e868c05c6, ``frontier``, ``packets``, seed 7 (the sweep on that fix, 33c26b2; 9 contacts):
at 58.9 s, at 0.7 m/s and -1 rad/s with the nominal 2 cm padding clear, the flank met a wall's tip that lay
between two of the rollout's samples (one per 5 cm of corner travel); with 2 cm sampling the run has none. Fixed
in control/controller.py: the chosen rollout is checked again every ``verify_spacing_m`` (1 cm) of corner travel
before it is sent, and vetoed if it touches (one short arc per cycle, not every rollout at 1 cm).

dm_train_img_37_s140, ``rrt``, ``packets``, seed 7 (3-5 contacts on 33c26b2 and 26c7100): at 54.3 s the robot,
having backed for 14 s with a convex wall tip 1.9 cm beside its flank (inside the self box all that time), turned
in place and met it with its rear corner. The tip was known from one revolution 37 s old, whose points stop 3 cm
short of it on one face and 6 cm on the other; the window's circle cleared by 1.5 cm, the truth's by -1 cm. Fixed
in mapping/hits.py and control/footprint.py: a held point no revolution has seen for ``stale_revolutions`` (10 s)
counts ``stale_margin_m`` (3 cm) bigger.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from drivers.sim.harness.lockstep import LockstepSim, RunSpec
from drivers.sim.harness.runs import consistent, load_config
from runtime.mapping.config import ProjectionConfig
from runtime.mapping.hits import BlindRegion, HitMemory, HitMemoryConfig
from runtime.mapping.projection import Projector
from runtime.messages import Revolution

from test_mapping_projection import cloud_rev

# In their own folder: the trainer's smoke tests train on tests/fixtures/maps/*.yaml, and dm_train_img_2584_c10 is
# a validation map (configs/splits/dev_validation.txt), which would become their only validation map.
COLLISIONS = Path(__file__).resolve().parent / "fixtures" / "maps" / "collisions"
CUT_MAP = COLLISIONS / "dm_train_img_37_s140.yaml"
TIP_MAP = COLLISIONS / "dm_train_img_2584_c10.yaml"
FAST_MAP = COLLISIONS / "he_06bc431757c382d508e2559e868c05c6.yaml"
BOX = BlindRegion((-0.36, 0.36), (-0.34, 0.34), 0.3, 0.306, 0.29)


def _side_wall_revolution(wall_y_m: float, seed: int = 0) -> Revolution:
    """A wall along y = wall_y_m beside the robot, 16 rings of noisy returns (sigma 1.5 cm along the beam), less
    those inside the self-filter box, as the lidar driver hands them on."""
    rng = np.random.default_rng(seed)
    azimuth = np.linspace(math.radians(30), math.radians(150), 2400)
    heights = np.linspace(0.15, 0.6, 16)
    a = np.repeat(azimuth, len(heights))
    z = np.tile(heights, len(azimuth))
    r = wall_y_m / np.sin(a) + rng.normal(0.0, 0.015, a.shape)
    x, y = r * np.cos(a), r * np.sin(a)
    kept = ~((np.abs(x) <= 0.36) & (np.abs(y) <= 0.34))
    return cloud_rev(x[kept], y[kept], z[kept])           # with the floor the downward lasers return


def _beside_wall_error_m(scan, wall_y_m: float) -> np.ndarray:
    """Range minus the true range to the wall, for the bins looking at it within 0.45 m."""
    a = scan.angles_rad
    truth = np.where(np.sin(a) > 0.05, wall_y_m / np.maximum(np.sin(a), 1e-9), np.inf)
    near = (truth < 0.45) & (np.abs(np.cos(a)) < 0.8)
    return scan.ranges_m[near] - truth[near]


def test_a_wall_the_self_filter_cuts_is_unknown_not_a_wall_behind_it():
    rev = _side_wall_revolution(0.345)                    # 5.5 cm beside the body, 5 mm outside the box
    biased = _beside_wall_error_m(Projector(ProjectionConfig(cut_window_m=0.0)).project(rev), 0.345)
    assert np.isfinite(biased).all() and np.mean(biased) > 0.005      # the far half of the noise: behind the wall
    scan = Projector(ProjectionConfig()).project(rev)
    err = _beside_wall_error_m(scan, 0.345)
    assert np.isnan(err).all()                            # unknown, not a wall placed 1 cm too far
    a = scan.angles_rad
    beside = (np.sin(a) > 0.9)
    assert not scan.no_return[beside].any()               # unknown is not "nothing there": nothing is cleared
    farther = _beside_wall_error_m(Projector(ProjectionConfig()).project(_side_wall_revolution(0.42)), 0.42)
    assert np.isfinite(farther).mean() > 0.9 and abs(np.nanmean(farther)) < 0.003   # seen whole: measured


def test_a_point_whose_bearing_falls_in_an_unknown_bin_outlives_the_ring():
    memory = HitMemory(HitMemoryConfig(memory_revolutions=3, median_beams=1))
    angles = -math.pi + (np.arange(720) + 0.5) * math.radians(0.5)
    wall = (np.linspace(-0.2, 0.2, 41), np.full(41, 0.38))        # 9 cm beside the body: outside the box
    ox, oy = np.zeros(41), np.zeros(41)
    heading, ranges = np.arctan2(wall[1], wall[0]), np.hypot(*wall)
    memory.add(ox, oy, heading, ranges, np.ones(41, bool), np.array([(0.0, 0.0, 0.0)]), BOX)
    unknown = (angles, (angles > math.radians(50)) & (angles < math.radians(130)))
    empty = np.zeros(0)
    for _ in range(6):                                    # the wall's bins now cut: the scans return nothing there
        memory.add(empty, empty, empty, empty, np.zeros(0, bool), np.array([(0.0, 0.0, 0.0)]), BOX, unknown)
    pts = memory.points(0.0, 0.0)
    assert len(pts) == 41 and pts.last_look.all() and memory.held == 41
    seen = (angles, np.zeros(720, bool))                  # a scan that measures those bins again: they go
    memory.add(empty, empty, empty, empty, np.zeros(0, bool), np.array([(0.0, 0.0, 0.0)]), BOX, seen)
    assert memory.held == 0 and len(memory.points(0.0, 0.0)) == 0


def _packets_run_without_contact(map_yaml: Path, explorer: str, max_sim_s: float):
    """A lock-step ``packets`` run, seed 7: no contact, the odometry within 3 cm (a contact makes it drift)."""
    settings, sim = consistent(*load_config(None), "packets")
    spec = RunSpec(map_yaml=map_yaml, explorer=explorer, seed=7, max_sim_s=max_sim_s)
    result = LockstepSim(spec, settings, sim).run()
    assert result.world.collisions == [] and result.collisions == 0
    assert result.odometry_drift_m < 0.03
    return result


def test_frontier_packets_seed7_turns_out_of_the_corner_without_contact():
    """The first 60 s (contact at 50.8 s before the fix)."""
    result = _packets_run_without_contact(CUT_MAP, "frontier", 60.0)
    assert result.curve[-1][1] > 0.3                      # it explored meanwhile


def test_a_point_held_in_an_unknown_sector_goes_once_it_is_far():
    """A fixed unknown sector (say, behind a mast) holds what falls into it only while that is near the robot."""
    memory = HitMemory(HitMemoryConfig(memory_revolutions=2, median_beams=1, keep_radius_m=3.0))
    angles = -math.pi + (np.arange(720) + 0.5) * math.radians(0.5)
    behind = (angles, np.abs(angles) > math.radians(170))        # the rear sector, every scan
    memory.add(np.zeros(1), np.zeros(1), np.array([math.pi]), np.array([1.0]), np.ones(1, bool),
               np.array([(0.0, 0.0, 0.0)]), BOX)                  # a point 1 m behind
    empty = np.zeros(0)
    for k in range(1, 5):                                         # driving straight ahead: it stays behind
        memory.add(empty, empty, empty, empty, np.zeros(0, bool), np.array([(0.5 * k, 0.0, 0.0)]), BOX, behind)
    assert memory.held == 1                                       # 3.0 m behind: still held
    memory.add(empty, empty, empty, empty, np.zeros(0, bool), np.array([(2.5, 0.0, 0.0)]), BOX, behind)
    assert memory.held == 0 and len(memory.points(2.5, 0.0)) == 0      # 3.5 m: no footprint matter


def test_unknown_bins_are_found_by_bearing_on_regular_and_irregular_scans():
    from runtime.mapping.hits import _in_unknown_bins
    angles = -math.pi + (np.arange(720) + 0.5) * math.radians(0.5)
    unknown = (angles > math.radians(50)) & (angles < math.radians(130))
    rng = np.random.default_rng(1)
    q = rng.uniform(-3.0, 3.0, (2000, 2))
    pose = np.array([0.2, -0.1, 0.7])
    regular = _in_unknown_bins(q[:, 0], q[:, 1], pose, angles, unknown)
    irregular = _in_unknown_bins(q[:, 0], q[:, 1], pose, angles + 1e-6, unknown)      # the searchsorted path
    c, s = math.cos(0.7), math.sin(0.7)
    u = c * (q[:, 0] - 0.2) + s * (q[:, 1] + 0.1)
    v = -s * (q[:, 0] - 0.2) + c * (q[:, 1] + 0.1)
    bearing = np.degrees(np.arctan2(v, u))
    clear_of_edges = (np.abs(bearing - 50) > 0.3) & (np.abs(bearing - 130) > 0.3)
    np.testing.assert_array_equal(regular, irregular)
    np.testing.assert_array_equal(regular[clear_of_edges], ((bearing > 50) & (bearing < 130))[clear_of_edges])


def test_rrt_packets_seed7_passes_the_corner_tip_beside_its_flank_without_contact():
    """The first 50 s (contact at 45.6 s before the fix, the tip 3 mm outside the self box)."""
    _packets_run_without_contact(TIP_MAP, "rrt", 50.0)


def test_frontier_packets_seed7_turning_fast_past_a_tip_checks_between_the_samples():
    """The first 60 s (contact at 58.9 s without the verification)."""
    _packets_run_without_contact(FAST_MAP, "frontier", 60.0)


def test_rrt_packets_seed7_turns_clear_of_a_tip_seen_once_long_ago():
    """dm_train_img_37_s140, ``rrt``: the first 60 s (2 contacts from 54.5 s with ``stale_margin_m`` = 0: the
    tip, seen by one revolution 37 s before and inside the self box since, was held 3 cm short)."""
    _packets_run_without_contact(CUT_MAP, "rrt", 60.0)
