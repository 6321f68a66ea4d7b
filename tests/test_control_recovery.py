"""Recovery motions: chosen clear over their own length, never deeper into the padding, abandoned on contact."""
from __future__ import annotations

import math

import numpy as np
import pytest

from runtime.control.recovery import Recovery, RecoveryConfig
from runtime.mapping.layers import snapshot_from_tri
from runtime.mapping.snapshot import FREE, OCCUPIED, GridGeometry, MapSnapshot
from runtime.messages import Pose2D
from runtime.robot import RobotGeometry

RES = 0.05
ROBOT = RobotGeometry()
A, B = 0.5 * ROBOT.length_m, 0.5 * ROBOT.width_m


def snap(tri: np.ndarray, res: float = RES) -> MapSnapshot:
    return snapshot_from_tri(tri, GridGeometry(res, 0.0, 0.0, *tri.shape), (0.0, 0.0), 0.0)


def touches(tri, x, y, yaw, res=RES, pad=0.0) -> bool:
    a, b = A + pad, B + pad
    u, v = np.meshgrid(np.linspace(-a, a, int(2 * a / 0.005) + 1), np.linspace(-b, b, int(2 * b / 0.005) + 1))
    c, s = math.cos(yaw), math.sin(yaw)
    ix = np.floor((x + c * u - s * v) / res).astype(int)
    iy = np.floor((y + s * u + c * v) / res).astype(int)
    ok = (ix >= 0) & (iy >= 0) & (ix < tri.shape[1]) & (iy < tri.shape[0])
    return bool((tri[iy[ok], ix[ok]] == OCCUPIED).any())


def arc(pose: Pose2D, v: float, w: float, t: float, dt: float = 0.005) -> list[tuple[float, float, float]]:
    x, y, yaw, out = pose.x_m, pose.y_m, pose.yaw_rad, []
    for _ in range(int(t / dt)):
        x += v * dt * math.cos(yaw + 0.5 * w * dt)
        y += v * dt * math.sin(yaw + 0.5 * w * dt)
        yaw += w * dt
        out.append((x, y, yaw))
    return out


def nosed_at_wall() -> tuple[np.ndarray, Pose2D]:
    """Facing a wall 1 cm beyond the bumper (inside the 2 cm padding), a wall 4 cm off its right side."""
    tri = np.full((80, 80), FREE, np.uint8)
    tri[:, 60:] = OCCUPIED                                  # wall face at x = 3.0
    tri[:28, :] = OCCUPIED                                  # wall face at y = 1.4
    pose = Pose2D(0.0, 3.0 - A - 0.01, 1.4 + B + 0.04, 0.0)
    return tri, pose


def test_nosed_at_a_wall_it_backs_away_and_the_motion_is_clear():
    tri, pose = nosed_at_wall()
    assert not touches(tri, pose.x_m, pose.y_m, 0.0) and touches(tri, pose.x_m, pose.y_m, 0.0, pad=0.02)
    rec = Recovery()
    motion = rec.choose(snap(tri), pose, 5.0)
    assert motion is not None and motion.v_mps < 0.0 and motion.clearance_gain_m >= 0.025   # 1 cm -> >= 3.5 cm
    assert rec.active is motion and motion.started_s == 5.0
    # independent sweep, with the stop margin: never touching the true rectangle
    path = arc(pose, motion.v_mps, motion.omega_radps, motion.duration_s + 0.05 / abs(motion.v_mps))
    assert not any(touches(tri, *p) for p in path[::4])


def test_toward_the_path_breaks_ties_in_open_space():
    tri = np.full((80, 80), FREE, np.uint8)
    pose = Pose2D(0.0, 2.0, 2.0, 0.0)
    rec = Recovery()
    plain = rec.choose(snap(tri), pose, 0.0)
    assert plain.name == rec.candidates()[0][0]             # nothing to gain anywhere: the first candidate
    behind = rec.choose(snap(tri), pose, 0.0, desired_yaw_rad=2.8)
    assert behind.heading_gain_rad > 0.3 and behind.omega_radps > 0     # turns left, towards the path behind


def test_a_motion_is_not_repeated_from_the_same_pose():
    tri = np.full((80, 80), FREE, np.uint8)
    tri[:, 60:] = OCCUPIED                                  # nose 1 cm from a wall, room to turn while backing
    pose = Pose2D(0.0, 3.0 - A - 0.01, 2.0, 0.0)
    rec = Recovery()
    names = [rec.choose(snap(tri), pose, t).name for t in (5.0, 11.0, 17.0)]
    assert len(set(names)) == 3                             # each try from here is a new motion
    nearby = Pose2D(0.0, pose.x_m - 0.05, pose.y_m, 0.0)    # 5 cm off: still "the same pose"
    assert rec.choose(snap(tri), nearby, 18.0).name not in names
    assert rec.choose(snap(tri), pose, 5.0 + 61.0).name == names[0]      # forgotten after repeat_memory_s
    elsewhere = Pose2D(0.0, pose.x_m - 0.3, pose.y_m + 0.2, 0.0)
    fresh = Recovery()
    first = fresh.choose(snap(tri), elsewhere, 0.0).name
    assert fresh.choose(snap(tri), pose, 1.0).name == names[0]           # another pose: the best motion again
    assert first != "" and fresh.choose(snap(tri), elsewhere, 2.0).name != first
    forgetful = Recovery(config=RecoveryConfig(repeat_memory_s=0.0))
    assert {forgetful.choose(snap(tri), pose, t).name for t in (5.0, 11.0)} == {names[0]}


def test_spin_needs_the_circumscribed_circle_clear():
    tri = np.full((80, 80), FREE, np.uint8)
    x, y = 2.025, 2.025
    tri[int((y + 0.36) / RES), int((x + 0.22) / RES)] = OCCUPIED   # in the circle, clear of the rectangle
    rec = Recovery(config=RecoveryConfig(distances_m=(0.25,), arc_radps=(0.4,)))
    m = rec.choose(snap(tri), Pose2D(0.0, x, y, 0.0), 0.0, desired_yaw_rad=2.9)
    assert m is not None and not m.name.startswith("spin")
    assert rec._clear_end(*rec._window(snap(tri), Pose2D(0.0, x, y, 0.0)), Pose2D(0.0, x, y, 0.0), 0.0, 0.6,
                          1.0) is None


def test_boxed_in_there_is_no_motion():
    res = 0.01
    tri = np.full((300, 300), FREE, np.uint8)
    tri[:, :117] = tri[:, 183:] = OCCUPIED
    tri[:118, :] = tri[182:, :] = OCCUPIED
    assert Recovery().choose(snap(tri, res), Pose2D(0.0, 1.5, 1.5, 0.0), 0.0) is None


def test_start_deeper_than_the_escape_depth_has_no_motion():
    tri = np.full((60, 60), FREE, np.uint8)
    tri[30, 34] = OCCUPIED                                   # 0.2 m ahead of the centre: inside the rectangle
    assert Recovery().choose(snap(tri), Pose2D(0.0, 1.5, 1.5, 0.0), 0.0) is None


def test_step_runs_the_motion_to_its_end_and_stops_on_contact():
    tri, pose = nosed_at_wall()
    rec = Recovery()
    motion = rec.choose(snap(tri), pose, 0.0)
    poses = arc(pose, motion.v_mps, motion.omega_radps, motion.duration_s, dt=0.05)
    commands = []
    for k, p in enumerate(poses):
        cmd = rec.step(snap(tri), Pose2D(0.05 * (k + 1), *p), 0.05 * (k + 1))
        if cmd is None:
            break
        commands.append(cmd)
    assert len(commands) >= len(poses) - 2 and all(c.v_mps == motion.v_mps for c in commands)
    assert rec.step(snap(tri), Pose2D(9.0, *poses[-1]), 9.0) is None and rec.active is None
    # again, but a wall appears right behind the robot half way: the motion stops at once
    motion = rec.choose(snap(tri), pose, 0.0)
    half = poses[len(poses) // 2]
    blocked = tri.copy()
    back_x = half[0] - A - 0.06
    blocked[:, : int(back_x / RES) + 1] = OCCUPIED
    assert rec.step(snap(blocked), Pose2D(1.0, *half), 1.0) is None and rec.active is None


def test_a_stalled_motion_is_abandoned_after_its_time_slack():
    tri, pose = nosed_at_wall()
    rec = Recovery(config=RecoveryConfig(time_slack=2.0))
    motion = rec.choose(snap(tri), pose, 0.0)
    assert rec.step(snap(tri), pose, motion.duration_s) is not None            # not moving yet, still in time
    assert rec.step(snap(tri), pose, 2.0 * motion.duration_s + 0.01) is None     # the base never moved


def test_config_checks():
    with pytest.raises(ValueError):
        RecoveryConfig(distances_m=())
    with pytest.raises(ValueError):
        RecoveryConfig(arc_radps=(0.0,))
    with pytest.raises(ValueError):
        RecoveryConfig(speed_mps=0.0)
    with pytest.raises(ValueError):
        RecoveryConfig(repeat_radius_m=-0.1)


@pytest.mark.parametrize("width_m,yaw_deg", [(0.75, 15.0), (0.80, 15.0), (0.80, 25.0)])
def test_nose_in_to_a_wall_of_a_narrow_passage_it_backs_while_turning_away(width_m, yaw_deg):
    """A passage narrower than the circumscribed circle (0.84 m), the nose's corner 1 cm from one wall: the first
    motion backs (or creeps forward) while turning away from that wall, towards the passage's axis; none repeats
    from the same pose."""
    cells = int(round(width_m / RES))
    tri = np.full((80, 120), OCCUPIED, np.uint8)
    tri[40:40 + cells, :] = FREE                            # the passage: y in [2.0, 2.0 + width)
    yaw = math.radians(yaw_deg)
    top = 2.0 + cells * RES
    pose = Pose2D(0.0, 3.0, top - 0.01 - (A * math.sin(yaw) + B * math.cos(yaw)), yaw)
    assert not touches(tri, pose.x_m, pose.y_m, yaw) and touches(tri, pose.x_m, pose.y_m, yaw, pad=0.02)
    rec = Recovery()
    motions = [rec.choose(snap(tri), pose, t, desired_yaw_rad=0.0) for t in (0.0, 6.0)]
    first = motions[0]
    assert first is not None and first.omega_radps < 0.0    # turning away from the wall (clockwise, yaw -> 0)
    assert first.v_mps < 0.0 or yaw_deg > 20.0              # backing, unless the rear has no room at 25 deg
    assert motions[1] is None or motions[1].name != first.name
    path = arc(pose, first.v_mps, first.omega_radps, first.duration_s)
    assert not any(touches(tri, *p) for p in path[::4])
    assert abs(path[-1][2]) < yaw                           # ends nearer the passage's axis
