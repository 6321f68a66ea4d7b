"""Braking past a convex corner (issue 12: each collision found is a bug, fixed with a closed-loop regression test of
its scene), and the unit tests of what fixed it.

dm_train_img_4899, ``frontier``, ``scan2d``, seed 7 (found on 6558938, the 240 dev maps outside the holdout split):
at 45.9 s the robot, at 0.78 m/s and converging on a wall by ~0.1 rad, had a convex corner ahead of its right front
corner, 2 cm outside the flank's 2 cm padding. A revolution put the corner's points a centimetre closer; every
target then collided at the nominal padding (0/230 legal) and the controller sent the zero command. That brake
was checked by nothing: v ramps down at 2 m/s^2 while omega ramps to zero, so the arc that was turning away
straightened and the front corner met the tip 0.14 s later (one contact). Fixed in control/controller.py
(``DwaController._descend``): with nothing legal while moving, the controller goes down the padding ladder to zero;
at each level the braking path is checked first (clear: brake), then the targets (the cheapest legal one drives).
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from drivers.sim.harness.lockstep import LockstepSim, RunSpec
from drivers.sim.harness.runs import consistent, load_config
from runtime.control import DwaController
from runtime.mapping.snapshot import FREE, OCCUPIED
from runtime.messages import Pose2D

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_control_controller import path_of, snap, sweep_collides, touches_occupied  # noqa: E402

BRAKE_MAP = Path(__file__).resolve().parent / "fixtures" / "maps" / "collisions" / "dm_train_img_4899.yaml"
HALF_LENGTH_M, HALF_WIDTH_M = 0.306, 0.29


def test_frontier_scan2d_seed7_turns_past_the_corner_instead_of_braking_onto_it():
    """First contact was at 46.06 s, 0.14 s after the first cycle with nothing legal."""
    settings, sim = consistent(*load_config(None), "scan2d")
    spec = RunSpec(map_yaml=BRAKE_MAP, explorer="frontier", seed=7, max_sim_s=52.0)
    result = LockstepSim(spec, settings, sim).run()
    assert result.world.collisions == [] and result.collisions == 0
    assert result.odometry_drift_m < 0.05


def _corner_scene(ahead_m: float, gap_m: float, converging_rad: float):
    """A block x >= 2.0, y < 1.5 (convex corner (2.0, 1.5)); the robot at 0.78 m/s, turning left at 0.13 rad/s,
    its front face ``ahead_m`` short of the corner's x, its right flank ``gap_m`` above the block's face, its
    heading ``converging_rad`` towards that face."""
    tri = np.full((80, 80), FREE, np.uint8)
    tri[:30, 40:] = OCCUPIED
    x, y = 2.0 - HALF_LENGTH_M - ahead_m, 1.5 + HALF_WIDTH_M + gap_m
    pose = Pose2D(0.0, x, y, -converging_rad)
    return tri, pose, (0.78, 0.13), path_of((x, y), (x + 3.0, y + 0.3))


def test_with_nothing_legal_at_the_padding_it_drives_a_checked_target_rather_than_brake_blind():
    ctl = DwaController()
    nominal = ctl.config.footprint_padding_m
    tri, pose, velocity, path = _corner_scene(0.0, 0.022, 0.06)
    assert not touches_occupied(tri, pose.x_m, pose.y_m, pose.yaw_rad)
    assert sweep_collides(tri, pose, 0.0, 0.0, start=velocity)         # the zero command's brake meets the block
    cmd, dbg = ctl.step(snap(tri), pose, velocity, path, 0.0)
    assert dbg.status == "ok" and dbg.padding_m < nominal
    assert dbg.padding_m >= 0.0                                         # never a target the map says touches
    assert not sweep_collides(tri, pose, dbg.v_mps[dbg.chosen], dbg.omega_radps[dbg.chosen], start=velocity)
    assert dbg.window.contains(cmd.v_mps, cmd.omega_radps)
    assert cmd.omega_radps > velocity[1]                               # it turns away harder


def test_at_the_nominal_padding_nothing_changes():
    """Farther back the same scene has legal targets at the nominal padding: the descent never runs."""
    ctl = DwaController()
    tri, pose, velocity, path = _corner_scene(0.1, 0.03, 0.06)
    cmd, dbg = ctl.step(snap(tri), pose, velocity, path, 0.0)
    assert dbg.status == "ok" and dbg.padding_m == ctl.config.footprint_padding_m


def test_where_the_brake_clears_it_brakes():
    """Nothing legal at the nominal padding, but the zero command's brake clears: it stops, as before the fix."""
    ctl = DwaController()
    tri, pose, velocity, path = _corner_scene(0.03, 0.022, 0.02)
    assert not sweep_collides(tri, pose, 0.0, 0.0, start=velocity)
    cmd, dbg = ctl.step(snap(tri), pose, velocity, path, 0.0)
    assert dbg.status == "no_legal_trajectory" and (cmd.v_mps, cmd.omega_radps) == (0.0, 0.0)


def test_where_no_level_clears_it_still_stops_and_says_so():
    """Steeper into the face: no target and no brake clears at any padding down to zero. The command is zero and
    the failure names the nominal padding's vetoes (what a caller reads to start a recovery)."""
    ctl = DwaController()
    tri, pose, velocity, path = _corner_scene(0.0, 0.022, 0.15)
    cmd, dbg = ctl.step(snap(tri), pose, velocity, path, 0.0)
    assert dbg.status == "no_legal_trajectory" and (cmd.v_mps, cmd.omega_radps) == (0.0, 0.0)
    assert dbg.padding_m == ctl.config.footprint_padding_m and dbg.failure.tally.get("collision", 0) > 0
