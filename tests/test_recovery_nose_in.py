"""Closed loop (autonomy + DWA + recovery, a unicycle behind the real command gate): a robot nosed into the wall
of a 0.8 m corridor, narrower than its circumscribed circle (0.84 m), so it may not rotate in place. The way out
is to back while turning the nose away from the wall; backing straight out and driving straight back in, again
and again, is what it did before recoveries scored the turn away and refused to repeat themselves."""
from __future__ import annotations

import math

import numpy as np

from runtime.control.footprint import ObstacleWindow
from runtime.control.recovery import _away_sign
from runtime.mapping.layers import snapshot_from_tri
from runtime.mapping.snapshot import FREE, OCCUPIED, GridGeometry
from runtime.messages import Pose2D
from test_autonomy import RES, ScriptedExplorer, run, touches


def corridor() -> np.ndarray:
    tri = np.full((60, 120), OCCUPIED, np.uint8)
    tri[20:36, 2:118] = FREE                      # y in [1.0, 1.8): 0.8 m wide
    return tri


def nose_in(yaw_deg: float = 24.0, gap_m: float = 0.01) -> Pose2D:
    yaw = math.radians(yaw_deg)
    reach = 0.306 * math.sin(yaw) + 0.29 * math.cos(yaw)     # the front-left corner above the centre
    return Pose2D(0.0, 2.0, 1.8 - reach - gap_m, yaw)


def test_the_nearest_wall_is_turned_away_from():
    tri = corridor()
    pose = nose_in()
    snap = snapshot_from_tri(tri, GridGeometry(RES, 0.0, 0.0, *tri.shape), (pose.x_m, pose.y_m), pose.yaw_rad)
    window = ObstacleWindow.around(snap, pose.x_m, pose.y_m, 1.5)
    assert _away_sign(window, pose, 0.306, 0.29) == -1.0          # the wall is ahead on the left: turn right
    back = Pose2D(0.0, pose.x_m, pose.y_m, pose.yaw_rad + math.pi)  # the same wall behind on the right: turn
    assert _away_sign(window, back, 0.306, 0.29) == -1.0            # right too (the rear swings left, off it)
    mirror = Pose2D(0.0, pose.x_m, 2.8 - pose.y_m, -pose.yaw_rad)    # nosed into the lower wall: turn left
    assert _away_sign(window, mirror, 0.306, 0.29) == 1.0


def test_a_robot_nosed_into_a_narrow_corridor_wall_backs_out_turning_away_and_never_repeats():
    tri = corridor()
    start = nose_in()
    assert not touches(tri, start.x_m, start.y_m, start.yaw_rad)
    explorer = ScriptedExplorer([(5.0, 1.4)])
    aut, poses = run(tri, start, explorer, 60.0)
    recovery_names = []
    for p in poses:
        assert not touches(tri, *p)
    assert explorer.reports == [((5.0, 1.4), "reached")], aut.outcomes
    history = aut.recovery.history
    for i, m in enumerate(history):
        recovery_names.append(m.name)
        for n in history[:i]:       # no motion twice from (about) the same pose
            same_pose = (math.hypot(m.start.x_m - n.start.x_m, m.start.y_m - n.start.y_m) <= 0.1
                         and abs(m.start.yaw_rad - n.start.yaw_rad) <= 0.2)
            assert not (same_pose and m.name == n.name), recovery_names
    if history:
        first = history[0]
        assert first.v_mps < 0 and first.omega_radps < 0, recovery_names    # backs while turning right
    assert max(p[0] for p in poses) > 4.5


def test_recovery_backs_turning_away_and_never_repeats_a_motion_from_the_same_pose():
    from runtime.control.recovery import Recovery
    tri = corridor()
    pose = nose_in(gap_m=0.003)
    snap = snapshot_from_tri(tri, GridGeometry(RES, 0.0, 0.0, *tri.shape), (pose.x_m, pose.y_m), pose.yaw_rad)
    rec = Recovery()
    names = []
    for k in range(4):
        m = rec.choose(snap, pose, float(k))
        assert m is not None
        names.append(m.name)
    assert names[0].startswith("back_right"), names          # backs turning the nose off the left wall (clearance
                                                              # alone picks it here too; the turn-away term decides ties)
    assert len(set(names)) == len(names), names               # never the same motion from the same pose
    rec.forget()                                              # a new goal: the first choice is free again
    assert rec.choose(snap, pose, 9.0).name == names[0]
