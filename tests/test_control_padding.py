"""Inside the padding: the controller never goes deeper, gets out, and the corner that used to trap it."""
from __future__ import annotations

import math

import numpy as np
import pytest

from drivers.scout.command_gate import CommandGate
from runtime.control import ControllerConfig, DwaController
from runtime.control.footprint import ObstacleWindow, clear_padding, pose_collides
from runtime.mapping.layers import snapshot_from_tri
from runtime.mapping.snapshot import FREE, OCCUPIED, GridGeometry, MapSnapshot
from runtime.messages import Path, Pose2D
from runtime.planning import PlannerConfig, plan
from runtime.robot import RobotGeometry

RES = 0.05
ROBOT = RobotGeometry()
A, B = 0.5 * ROBOT.length_m, 0.5 * ROBOT.width_m


def snap(tri: np.ndarray) -> MapSnapshot:
    return snapshot_from_tri(tri, GridGeometry(RES, 0.0, 0.0, *tri.shape), (0.0, 0.0), 0.0)


def touches(tri: np.ndarray, x: float, y: float, yaw: float, pad: float = 0.0) -> bool:
    """Independent of footprint.py: dense points (5 mm) on and inside the rectangle padded by ``pad``."""
    a, b = A + pad, B + pad
    u, v = np.meshgrid(np.linspace(-a, a, int(2 * a / 0.005) + 1), np.linspace(-b, b, int(2 * b / 0.005) + 1))
    c, s = math.cos(yaw), math.sin(yaw)
    ix = np.floor((x + c * u - s * v) / RES).astype(int)
    iy = np.floor((y + s * u + c * v) / RES).astype(int)
    ok = (ix >= 0) & (iy >= 0) & (ix < tri.shape[1]) & (iy < tri.shape[0])
    return bool((tri[iy[ok], ix[ok]] == OCCUPIED).any())


def corner_room() -> np.ndarray:
    """A 4 x 4 m room whose bottom-left corner (0.5, 0.5) the robot will be nosed into."""
    tri = np.full((80, 80), FREE, np.uint8)
    tri[:10, :] = tri[-2:, :] = OCCUPIED
    tri[:, :10] = tri[:, -2:] = OCCUPIED
    return tri


def nosed_into_corner(tri: np.ndarray, yaw: float) -> Pose2D:
    """The pose on the corner's diagonal, heading ``yaw``, that clears the true rectangle by under 1 cm: inside
    the 2 cm padding, as after the drive that trapped the old controller."""
    window = ObstacleWindow.around(snap(tri), 1.0, 1.0, 2.0)
    lo, hi = 0.5, 1.5                         # distance along the diagonal from the corner: touching .. clear
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        p = 0.5 + mid / math.sqrt(2.0)
        lo, hi = (mid, hi) if pose_collides(window, p, p, yaw, A, B) else (lo, mid)
    p = 0.5 + (hi + 0.008) / math.sqrt(2.0)
    return Pose2D(0.0, p, p, yaw)


def drive(tri, pose, goal_xy, seconds, config=ControllerConfig(), replan_s=1.0):
    """Closed loop at 20 Hz: DWA -> the real command gate (50 Hz ramp) -> a unicycle; replanning every second.
    Returns (poses, debugs)."""
    s = snap(tri)
    ctl = DwaController(ROBOT, config)
    gate = CommandGate(ROBOT)
    x, y, yaw = pose.x_m, pose.y_m, pose.yaw_rad
    poses, debugs, path = [], [], None
    cmd = (0.0, 0.0)
    for k in range(int(seconds / 0.05)):
        now = 0.05 * k
        if path is None or k % int(replan_s / 0.05) == 0:
            path = plan(s, (x, y), goal_xy, PlannerConfig(start_escape_radius_m=0.5))
        command, dbg = ctl.step(s, Pose2D(now, x, y, yaw), (gate.v_mps, gate.omega_radps), path, now)
        debugs.append(dbg)
        if dbg.status == "goal_reached":
            break
        cmd = (command.v_mps, command.omega_radps)
        for _ in range(5):                        # the gate ramps at 100 Hz here, the base follows exactly
            v, w = gate.limit(*cmd, 0.01)
            x += v * 0.01 * math.cos(yaw + 0.5 * w * 0.01)
            y += v * 0.01 * math.sin(yaw + 0.5 * w * 0.01)
            yaw += w * 0.01
            poses.append((x, y, yaw))
    return poses, debugs


@pytest.mark.parametrize("yaw", [-3 * math.pi / 4, -3 * math.pi / 4 + 0.4, math.pi + 0.2])
def test_robot_nosed_into_a_corner_inside_its_padding_drives_out_without_touching(yaw):
    tri = corner_room()
    start = nosed_into_corner(tri, yaw)
    assert not touches(tri, start.x_m, start.y_m, yaw) and touches(tri, start.x_m, start.y_m, yaw, 0.02)
    poses, debugs = drive(tri, start, (3.0, 3.0), 25.0)
    assert debugs[0].status == "ok" and debugs[0].padding_m < 0.02       # the old controller: 251 vetoes here
    assert not any(touches(tri, *p) for p in poses[::2])
    assert all(d.status != "no_legal_trajectory" for d in debugs)
    back_to_nominal = next(i for i, d in enumerate(debugs) if d.padding_m == 0.02)
    assert back_to_nominal * 0.05 < 5.0
    assert debugs[-1].status == "goal_reached"


def test_inside_the_padding_the_chosen_rollout_never_goes_deeper():
    rng = np.random.default_rng(8)
    tri = corner_room()
    tri[40:44, 30:50] = OCCUPIED                     # a bar in the middle, to be pressed against
    s = snap(tri)
    ctl = DwaController()
    levels = ctl.config.padding_levels_m()
    inside = 0
    for _ in range(60):
        x, y, yaw = rng.uniform(0.7, 3.3), rng.uniform(0.7, 3.3), rng.uniform(-math.pi, math.pi)
        window = ObstacleWindow.around(s, x, y, 1.0)
        pad = clear_padding(window, x, y, yaw, A, B, levels)
        if pad is None or pad >= 0.02:
            continue
        inside += 1
        path = Path(0.0, np.array([(x, y), (2.0, 3.2)]))
        cmd, dbg = ctl.step(s, Pose2D(0.0, x, y, yaw), (0.0, 0.0), path, 0.0)
        assert dbg.padding_m == pad
        if dbg.status != "ok":
            continue
        xy, yaws = dbg.chosen_xy_m, dbg.chosen_yaw_rad
        for (px, py), pyaw in zip(xy, yaws):
            assert not pose_collides(window, px, py, pyaw, A + pad, B + pad)
            if pad >= 0.0:
                assert not touches(tri, px, py, pyaw)
    assert inside >= 5


def test_padding_ladder_is_nominal_first_and_bounded_by_the_escape_depth():
    cfg = ControllerConfig()
    levels = cfg.padding_levels_m()
    assert levels[0] == cfg.footprint_padding_m and levels[-1] == -cfg.escape_depth_m and 0.0 in levels
    assert list(levels) == sorted(levels, reverse=True)
    assert max(-np.diff(levels)) <= cfg.padding_step_m + 1e-9
    assert ControllerConfig(escape_depth_m=0.0).padding_levels_m()[-1] == 0.0
    with pytest.raises(ValueError):
        ControllerConfig(padding_step_m=0.0)


def test_where_the_pose_touches_at_the_slow_padding_only_slow_targets_are_legal():
    """dm_train_img_3064_s80 (frontier, scan2d, seed 7): the pose touched at zero padding, so the rollouts were
    checked on a body shrunk 1 cm, and DWA accelerated out along the wall at 0.7 m/s and 1.0 rad/s: the body's
    corner swung onto it (5 contacts). he_448e9d32 (the same): it touched at 1 cm, the rollouts had no margin, and
    0.6 m/s with the odometry 1 cm off met the wall (4 contacts). Below slow_padding_m, a target may move the
    footprint at most inside_padding_speed_mps."""
    tri = np.full((60, 120), FREE, np.uint8)
    tri[40:, :] = OCCUPIED                                   # a wall face at y = 2.0
    pose = Pose2D(0.0, 2.0, 2.0 - B + 0.005, 0.0)             # driving along it, its side 5 mm into the face
    path = Path(stamp_s=0.0, xy_m=np.array([[2.0, 1.6], [5.0, 1.6]]))
    cfg = ControllerConfig()
    _, dbg = DwaController(ROBOT, cfg).step(snap(tri), pose, (0.5, 0.0), path, now=0.0)
    assert dbg.padding_m is not None and dbg.padding_m < 0.0
    legal = dbg.veto_code == 0
    speed = np.abs(dbg.v_mps) + np.abs(dbg.omega_radps) * ROBOT.circumscribed_radius_m
    assert legal.any() and speed[legal].max() <= cfg.inside_padding_speed_mps + 1e-9
    assert dbg.veto_tally.get("too_fast_inside_padding", 0) > 0
    near = Pose2D(0.0, 2.0, 2.0 - B - 0.005, 0.0)             # 5 mm from it: no margin left, still slow
    _, at_zero = DwaController(ROBOT, cfg).step(snap(tri), near, (0.5, 0.0), path, now=0.0)
    assert at_zero.padding_m == 0.0 < cfg.slow_padding_m
    legal = at_zero.veto_code == 0
    speed = np.abs(at_zero.v_mps) + np.abs(at_zero.omega_radps) * ROBOT.circumscribed_radius_m
    assert legal.any() and speed[legal].max() <= cfg.inside_padding_speed_mps + 1e-9
    loose = ControllerConfig(slow_padding_m=0.0)                # the rule below zero only: fast again at 5 mm
    _, fast = DwaController(ROBOT, loose).step(snap(tri), near, (0.5, 0.0), path, now=0.0)
    assert "too_fast_inside_padding" not in fast.veto_tally
    assert (np.abs(fast.v_mps) + np.abs(fast.omega_radps) * ROBOT.circumscribed_radius_m)[fast.veto_code == 0].max() \
        > loose.inside_padding_speed_mps
    clear = Pose2D(0.0, 2.0, 1.5, 0.0)                        # 21 cm from the wall: any speed
    _, free = DwaController(ROBOT, cfg).step(snap(tri), clear, (0.5, 0.0), path, now=0.0)
    assert free.padding_m == cfg.footprint_padding_m and "too_fast_inside_padding" not in free.veto_tally
    bare = ControllerConfig(footprint_padding_m=0.0)         # no padding: never slowed at the nominal padding
    _, nominal = DwaController(ROBOT, bare).step(snap(tri), clear, (0.5, 0.0), path, now=0.0)
    assert nominal.padding_m == 0.0 and "too_fast_inside_padding" not in nominal.veto_tally
