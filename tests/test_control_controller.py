"""DwaController end to end: safety in random scenes, the rotation rule, boxed in, goal handling, closed loop."""
from __future__ import annotations

import math

import numpy as np
import pytest

from drivers.scout.command_gate import _ramp as gate_ramp
from runtime.control import ControllerConfig, DwaController, NoLegalTrajectory, goal_reached
from runtime.mapping.layers import snapshot_from_tri
from runtime.mapping.snapshot import FREE, OCCUPIED, GridGeometry, MapSnapshot
from runtime.messages import Goal, MotionState, Path, Pose2D
from runtime.planning import plan
from runtime.robot import RobotGeometry

RES = 0.05
ROBOT = RobotGeometry()


def snap(tri: np.ndarray) -> MapSnapshot:
    return snapshot_from_tri(tri, GridGeometry(RES, 0.0, 0.0, *tri.shape), (0.0, 0.0), 0.0)


def path_of(*xy) -> Path:
    return Path(0.0, np.array(xy, dtype=float))


def footprint_local(a=0.306, b=0.29, step=0.005) -> np.ndarray:
    """Dense points on and inside the true (unpadded) rectangle: boundary every 5 mm, interior every 2.5 cm."""
    u = np.arange(-a, a + 1e-9, step)
    v = np.arange(-b, b + 1e-9, step)
    edge = np.concatenate((np.column_stack((u, np.full_like(u, b))), np.column_stack((u, np.full_like(u, -b))),
                           np.column_stack((np.full_like(v, a), v)), np.column_stack((np.full_like(v, -a), v))))
    gu, gv = np.meshgrid(np.arange(-a, a, 0.025), np.arange(-b, b, 0.025))
    return np.concatenate((edge, np.column_stack((gu.ravel(), gv.ravel()))))


LOCAL = footprint_local()


def touches_occupied(tri: np.ndarray, x, y, yaw) -> bool:
    """Any dense footprint point, at any of the given poses (scalars or arrays), in an OCCUPIED cell."""
    x, y, yaw = (np.atleast_1d(np.asarray(q, float))[:, None] for q in (x, y, yaw))
    c, s = np.cos(yaw), np.sin(yaw)
    ix = np.floor((x + c * LOCAL[:, 0] - s * LOCAL[:, 1]) / RES).astype(int)
    iy = np.floor((y + s * LOCAL[:, 0] + c * LOCAL[:, 1]) / RES).astype(int)
    inside = (ix >= 0) & (iy >= 0) & (ix < tri.shape[1]) & (iy < tri.shape[0])
    return bool((tri[iy[inside], ix[inside]] == OCCUPIED).any())


def sweep_collides(tri, pose: Pose2D, v, omega, horizon=1.5, dt=0.005, start=None) -> bool:
    """Independent check of what the robot drives towards target (v, omega): from the measured velocity ``start``
    (default: already at the target, a constant arc) the command gate's ramp at the robot's limits, then holding;
    unicycle Euler steps of 5 ms, dense footprint points."""
    cv, cw = (v, omega) if start is None else start
    xs, ys, yaws = [], [], []
    x, y, yaw = pose.x_m, pose.y_m, pose.yaw_rad
    for _ in range(int(round(horizon / dt))):
        nv = gate_ramp(cv, v, dt, ROBOT.max_accel_mps2, ROBOT.max_decel_mps2)
        nw = gate_ramp(cw, omega, dt, ROBOT.max_alpha_radps2, ROBOT.max_alpha_radps2)
        vm, wm = 0.5 * (cv + nv), 0.5 * (cw + nw)
        x += vm * dt * math.cos(yaw + 0.5 * wm * dt)
        y += vm * dt * math.sin(yaw + 0.5 * wm * dt)
        yaw += wm * dt
        cv, cw = nv, nw
        xs.append(x), ys.append(y), yaws.append(yaw)
    return touches_occupied(tri, np.array(xs), np.array(ys), np.array(yaws))


def random_scene(rng: np.random.Generator):
    tri = np.full((80, 80), FREE, np.uint8)
    tri[0, :] = tri[-1, :] = tri[:, 0] = tri[:, -1] = OCCUPIED
    for _ in range(rng.integers(3, 10)):                     # boxes and bars
        y0, x0 = rng.integers(1, 75, size=2)
        h, w = rng.integers(1, 12, size=2)
        tri[y0:y0 + h, x0:x0 + w] = OCCUPIED
    tri[rng.random(tri.shape) < 0.004] = OCCUPIED              # speckle
    while True:
        x, y, yaw = rng.uniform(0.5, 3.5), rng.uniform(0.5, 3.5), rng.uniform(-math.pi, math.pi)
        if not touches_occupied(tri, x, y, yaw):
            break
    v = rng.uniform(-0.2, 0.6)
    omega = rng.uniform(-0.8, 0.8)
    goal = rng.uniform(0.3, 3.7, size=2)
    return tri, Pose2D(0.0, x, y, yaw), (v, omega), path_of((x, y), goal)


def test_never_chooses_a_colliding_trajectory_in_random_scenes():
    rng = np.random.default_rng(2024)
    ctl = DwaController()
    chosen = vetoed = failures = 0
    for _ in range(40):
        tri, pose, vel, path = random_scene(rng)
        cmd, dbg = ctl.step(snap(tri), pose, vel, path, 0.0)
        assert dbg.status in ("ok", "no_legal_trajectory", "goal_reached")
        vetoed += dbg.veto_tally.get("collision", 0)
        if dbg.status == "ok":
            chosen += 1
            assert dbg.why(dbg.chosen) == ""
            # what the robot drives: the gate's ramp from the measured velocity to the chosen target
            assert not sweep_collides(tri, pose, dbg.v_mps[dbg.chosen], dbg.omega_radps[dbg.chosen], start=vel)
            assert dbg.window.contains(cmd.v_mps, cmd.omega_radps)    # the command is one period of that ramp
        elif dbg.status == "no_legal_trajectory":
            failures += 1
            assert (cmd.v_mps, cmd.omega_radps) == (0.0, 0.0)
    assert chosen >= 15 and failures >= 2 and vetoed > 2000        # the scenes are crowded enough for the check to mean something


def test_vetoed_trajectories_really_collide():
    rng = np.random.default_rng(99)
    ctl = DwaController(config=ControllerConfig(footprint_padding_m=0.0))
    confirmed = 0
    for _ in range(4):
        tri, pose, vel, path = random_scene(rng)
        _, dbg = ctl.step(snap(tri), pose, vel, path, 0.0)
        idx = [i for i, r in enumerate(dbg.veto) if r == "collision"]
        for i in idx[:: max(1, len(idx) // 5)]:
            # sampled at <= 5 cm of corner travel, so the dense sweep must find the contact too
            assert sweep_collides(tri, pose, dbg.v_mps[i], dbg.omega_radps[i], horizon=1.55, start=vel)
            confirmed += 1
    assert confirmed >= 5


def test_rotation_in_place_only_where_the_circumscribed_circle_is_clear():
    ctl = DwaController()
    x, y = 2.025, 2.025
    path = path_of((x, y), (0.5, y))                  # the path is behind the robot: it wants to turn round
    open_tri = np.full((80, 80), FREE, np.uint8)
    cmd, dbg = ctl.step(snap(open_tri), Pose2D(0.0, x, y, 0.0), (0.0, 0.0), path, 0.0)
    assert dbg.status == "ok" and abs(cmd.omega_radps) > 0 and abs(cmd.v_mps) <= 0.02
    # an obstacle inside the circumscribed circle (0.42 m) but clear of the rectangle: off the front-left corner
    tight = open_tri.copy()
    tight[int((y + 0.36) / RES), int((x + 0.22) / RES)] = OCCUPIED
    cmd, dbg = ctl.step(snap(tight), Pose2D(0.0, x, y, 0.0), (0.0, 0.0), path, 0.0)
    in_place = [i for i in range(dbg.n_candidates) if abs(dbg.v_mps[i]) <= 0.02 and dbg.omega_radps[i] != 0]
    swept_clear = [i for i in in_place if dbg.first_hit[i] < 0]
    assert swept_clear and all(dbg.why(i) == "rotation_blocked" for i in swept_clear)   # clear sweep, still no
    assert all(dbg.why(i) == "collision" for i in in_place if i not in swept_clear)
    assert dbg.veto_tally["rotation_blocked"] == len(swept_clear)
    assert dbg.status == "ok" and not (abs(cmd.v_mps) <= 0.02 and cmd.omega_radps != 0.0)


def test_boxed_in_gives_zero_command_and_the_tally():
    # 1 cm cells: walls 4 mm (x) and 1 cm (y) beyond the nominally padded rectangle (0.326 x 0.310 half-extents).
    # From rest the slowest straight sample moves 7.5 mm in the horizon and the slowest turn 0.0225 rad: nothing
    # is legal, yet the start itself is clear at the nominal padding (so the padding ladder does not apply).
    res = 0.01
    tri = np.full((300, 300), FREE, np.uint8)
    x, y = 1.5, 1.5
    tri[:, :117] = tri[:, 183:] = OCCUPIED           # inner edges at x = 1.17 and 1.83
    tri[:118, :] = tri[182:, :] = OCCUPIED           # inner edges at y = 1.18 and 1.82
    s = snapshot_from_tri(tri, GridGeometry(res, 0.0, 0.0, *tri.shape), (x, y), 0.0)
    ctl = DwaController()
    cmd, dbg = ctl.step(s, Pose2D(0.0, x, y, 0.0), (0.0, 0.0), path_of((x, y), (2.8, 1.5)), 4.0)
    assert dbg.padding_m == ctl.config.footprint_padding_m
    assert (cmd.v_mps, cmd.omega_radps, cmd.stamp_s) == (0.0, 0.0, 4.0)
    assert dbg.status == "no_legal_trajectory" and isinstance(dbg.failure, NoLegalTrajectory)
    assert sum(dbg.failure.tally.values()) == dbg.failure.candidates == dbg.n_candidates > 0
    assert dbg.failure.tally.get("collision", 0) > 0 and set(dbg.failure.tally) <= {"collision", "rotation_blocked"}
    assert "no legal trajectory" in str(dbg.failure) and dbg.n_legal == 0
    assert all(dbg.why(i) for i in range(dbg.n_candidates))


def test_start_overlapping_an_obstacle_beyond_the_escape_depth_vetoes_everything():
    tri = np.full((60, 60), FREE, np.uint8)
    x, y = 1.5, 1.5
    tri[int(y / RES), int((x + 0.2) / RES)] = OCCUPIED        # a cell well inside the rectangle
    ctl = DwaController()
    cmd, dbg = ctl.step(snap(tri), Pose2D(0.0, x, y, 0.0), (0.0, 0.0), path_of((x, y), (2.8, 1.5)), 1.0)
    assert dbg.status == "no_legal_trajectory" and (cmd.v_mps, cmd.omega_radps) == (0.0, 0.0)
    assert dbg.padding_m is None and dbg.failure.tally == {"start_in_collision": dbg.n_candidates}


def test_driving_fast_at_a_wall_brakes_and_the_chosen_ramp_stops_short():
    tri = np.full((60, 60), FREE, np.uint8)
    tri[:, 40] = OCCUPIED                              # wall at x = 2.0 m
    ctl = DwaController()
    pose = Pose2D(0.0, 1.2, 1.5, 0.0)                  # front bumper 0.5 m from the wall, at full speed
    cmd, dbg = ctl.step(snap(tri), pose, MotionState(0.0, 1.0, 0.0), path_of((1.2, 1.5), (2.5, 1.5)), 1.0)
    assert dbg.status == "ok"
    # holding anything near full speed for the horizon hits the wall; what is legal brakes hard, now
    fast = dbg.v_mps >= 0.7
    assert fast.any() and all(dbg.why(i) == "collision" for i in np.flatnonzero(fast))
    assert cmd.v_mps == pytest.approx(dbg.window.v_min_mps) and dbg.window.v_min_mps > 0.8
    assert dbg.chosen_xy_m[:, 0].max() + 0.306 + ctl.config.footprint_padding_m < 2.0
    assert not sweep_collides(tri, pose, dbg.v_mps[dbg.chosen], dbg.omega_radps[dbg.chosen], start=(1.0, 0.0))


def test_driving_fast_at_a_wall_too_close_to_stop_has_no_legal_trajectory():
    tri = np.full((60, 60), FREE, np.uint8)
    tri[:, 40] = OCCUPIED
    ctl = DwaController()
    pose = Pose2D(0.0, 1.55, 1.5, 0.0)                 # bumper 0.13 m off; braking from 1 m/s takes 0.25 m
    cmd, dbg = ctl.step(snap(tri), pose, MotionState(0.0, 1.0, 0.0), path_of((1.55, 1.5), (2.5, 1.5)), 1.0)
    assert dbg.status == "no_legal_trajectory" and (cmd.v_mps, cmd.omega_radps) == (0.0, 0.0)
    assert dbg.failure.tally == {"collision": dbg.n_candidates}


def test_goal_reached_and_no_path():
    tri = np.full((40, 40), FREE, np.uint8)
    ctl = DwaController(config=ControllerConfig(goal_tolerance_m=0.2))
    pose = Pose2D(0.0, 1.0, 1.0, 0.0)
    cmd, dbg = ctl.step(snap(tri), pose, (0.3, 0.0), path_of((0.0, 1.0), (1.1, 1.1)), 2.0)
    assert dbg.status == "goal_reached" and cmd.v_mps == 0.0 and cmd.omega_radps == 0.0
    cmd, dbg = ctl.step(snap(tri), pose, (0.3, 0.0), None, 2.0)
    assert dbg.status == "no_path" and cmd.v_mps == 0.0
    assert goal_reached(pose, (1.1, 1.0), 0.15) and not goal_reached(pose, (1.2, 1.0), 0.15)
    assert goal_reached(pose, Goal(0.0, 1.0, 1.1, "frontier"), 0.15)
    assert goal_reached(pose, path_of((0.0, 0.0), (1.05, 0.95)), 0.1)


def test_straight_path_in_open_space_goes_straight_and_speeds_up():
    tri = np.full((80, 80), FREE, np.uint8)
    ctl = DwaController()
    pose = Pose2D(0.0, 0.5, 2.0, 0.0)
    cmd, dbg = ctl.step(snap(tri), pose, (0.5, 0.0), path_of((0.5, 2.0), (3.8, 2.0)), 0.0)
    assert cmd.v_mps == pytest.approx(dbg.window.v_max_mps)
    assert abs(cmd.omega_radps) < 0.05
    assert dbg.chosen == int(np.argmin(dbg.total_cost))
    assert set(dbg.critic_costs) == {"obstacle_clearance", "path_alignment", "goal_distance",
                                     "forward_preference", "oscillation", "inflation", "padding_escape"}
    assert dbg.chosen_xy_m[-1, 0] > pose.x_m + 0.5


def test_closed_loop_follows_a_planned_path_round_a_corner_without_touching():
    # an L-shaped corridor 1.2 m wide: east along the bottom, then north
    tri = np.full((100, 100), OCCUPIED, np.uint8)
    tri[5:29, 5:95] = FREE
    tri[5:95, 71:95] = FREE
    s = snap(tri)
    start, goal = (0.6, 0.85), (4.15, 4.3)
    path = plan(s, start, goal)
    ctl = DwaController()
    x, y, yaw = start[0], start[1], 0.0
    v = w = 0.0
    dt = 0.05
    for k in range(600):
        cmd, dbg = ctl.step(s, Pose2D(k * dt, x, y, yaw), (v, w), path, k * dt)
        if dbg.status == "goal_reached":
            break
        assert dbg.status == "ok", dbg.failure
        v, w = cmd.v_mps, cmd.omega_radps
        x += v * dt * math.cos(yaw + 0.5 * w * dt)
        y += v * dt * math.sin(yaw + 0.5 * w * dt)
        yaw += w * dt
        assert not touches_occupied(tri, x, y, yaw)
    assert math.hypot(x - goal[0], y - goal[1]) <= ctl.config.goal_tolerance_m
    assert k * dt < 20.0                                 # ~7 m of path: it did not crawl
