"""Each critic's effect, on hand-built rollouts."""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from runtime.control.critics import (CriticContext, ForwardPreferenceConfig, ForwardPreferenceCritic,
                                     GoalDistanceCritic, ObstacleClearanceConfig, ObstacleClearanceCritic,
                                     OscillationConfig, OscillationCritic, PathAlignmentCritic)
from runtime.control.dwa import TrajectoryGenerator
from runtime.control.local_path import LocalPath
from runtime.messages import Pose2D
from runtime.robot import RobotGeometry

ROBOT = RobotGeometry()


def context(v, omega, pose=Pose2D(0.0, 0.0, 0.0, 0.0), path=((0.0, 0.0), (5.0, 0.0)), dist=None, now=0.0):
    v = np.asarray(v, float)
    omega = np.asarray(omega, float)
    rollouts = TrajectoryGenerator(ROBOT, 1.5, 0.05).rollouts(pose, v, omega)
    local = LocalPath.of(np.asarray(path, float), pose.x_m, pose.y_m, 1.5, 0.05)
    if dist is None:
        dist = np.full(rollouts.x_m.shape, 10.0)
    return CriticContext(rollouts=rollouts, pose=pose, velocity=(0.0, 0.0), obstacle_dist_m=dist,
                         local_path=local, robot=ROBOT, now_s=now)


def test_obstacle_clearance_grades_by_distance_and_ignores_far_obstacles():
    critic = ObstacleClearanceCritic(ObstacleClearanceConfig(comfort_m=0.3))
    t = context([0.5], [0.0]).rollouts.t_s.shape[0]
    r_in = ROBOT.inscribed_radius_m
    dist = np.stack([np.full(t, r_in + 0.05), np.full(t, r_in + 0.2), np.full(t, r_in + 0.5)])
    ctx = context([0.5, 0.5, 0.5], [0.0, 0.0, 0.0], dist=dist)
    cost = critic.evaluate(ctx).cost
    assert cost[0] > cost[1] > cost[2] == 0.0
    assert cost[0] == pytest.approx(1 - 0.05 / 0.3)
    # the mean over poses: a brief close pass costs less than staying close
    brief = np.full(t, r_in + 0.5)
    brief[: t // 4] = r_in + 0.05
    ctx = context([0.5, 0.5], [0.0, 0.0], dist=np.stack([brief, dist[0]]))
    c = critic.evaluate(ctx).cost
    assert 0.0 < c[0] < c[1]


def test_path_alignment_prefers_staying_on_the_path_and_facing_along_it():
    critic = PathAlignmentCritic()
    ctx = context([0.5, 0.5, 0.5], [0.0, 0.6, -0.6])
    cost = critic.evaluate(ctx).cost
    assert cost[0] < cost[1] and cost[0] < cost[2]
    assert cost[1] == pytest.approx(cost[2], rel=1e-6)        # symmetric about the path
    # facing away from the path: rotating in place towards it is cheaper than holding still in heading
    behind = Pose2D(0.0, 0.0, 0.0, math.pi - 0.3)
    ctx = context([0.0, 0.0, 0.0], [0.1, -0.1, 1e-9], pose=behind)
    c = critic.evaluate(ctx).cost
    # turning left (positive) from pi - 0.3 goes the long way round past pi; turning right reduces the error
    assert c[1] < c[2] < c[0]


def test_goal_distance_rewards_progress_towards_the_carrot():
    critic = GoalDistanceCritic()
    ctx = context([0.8, 0.3, -0.2, 0.8], [0.0, 0.0, 0.0, 1.0])
    cost = critic.evaluate(ctx).cost
    assert cost[0] < cost[1] < cost[2]
    assert cost[0] < cost[3]


def test_forward_preference_speed_and_slowdown_and_reverse():
    critic = ForwardPreferenceCritic(ForwardPreferenceConfig(slowdown_radius_m=1.0, reverse_penalty=1.0))
    far = context([1.0, 0.5, -0.2], [0.0, 0.0, 0.0])
    c = critic.evaluate(far).cost
    assert c[0] == pytest.approx(0.0) and c[0] < c[1] < c[2]
    # 0.4 m from the goal the wanted speed is 0.4 m/s: slower wins now
    near = context([1.0, 0.4], [0.0, 0.0], path=((0.0, 0.0), (0.4, 0.0)))
    c = critic.evaluate(near).cost
    assert c[1] < c[0] and c[1] == pytest.approx(0.0, abs=0.06)
    # reversing costs more than going forward at the same speed error
    both = context([0.3, -0.3], [0.0, 0.0], path=((0.0, 0.0), (0.0, 0.0001)))
    c = critic.evaluate(both).cost
    assert c[1] > c[0] + 0.9


def test_forward_preference_turns_first_when_facing_away_from_the_path():
    critic = ForwardPreferenceCritic(ForwardPreferenceConfig(rotate_to_heading_rad=0.6))
    for yaw, wanted in ((0.8, 0.0), (0.61, 0.0), (0.59, 1.0 - 0.6 * 0.59 / 1.57), (0.1, 1.0 - 0.6 * 0.1 / 1.57),
                        (-0.8, 0.0)):
        ctx = context([0.0, 0.5, 1.0], [0.0, 0.0, 0.0], pose=Pose2D(0.0, 0.0, 0.0, yaw))
        assert critic.wanted_speed(ctx) == pytest.approx(wanted)
        np.testing.assert_array_equal(critic.evaluate(ctx).cost, critic.reference(ctx))
    off = ForwardPreferenceCritic(ForwardPreferenceConfig(rotate_to_heading_rad=0.0))
    assert off.wanted_speed(context([0.5], [0.0], pose=Pose2D(0.0, 0.0, 0.0, 0.8))) > 0.5
    t = context([0.5], [0.0]).rollouts.t_s.shape[0]
    walled = context([0.0, 0.5], [0.0, 0.0], pose=Pose2D(0.0, 0.0, 0.0, 0.8), dist=np.full((2, t), 0.4))
    walled = replace(walled, start_dist_m=0.4)          # inside the circumscribed radius: it may not rotate here
    assert critic.wanted_speed(walled) > 0.5
    with pytest.raises(ValueError):
        ForwardPreferenceConfig(rotate_to_heading_rad=-0.1)


def test_oscillation_penalises_undoing_a_flip_until_the_robot_moves_on():
    critic = OscillationCritic(OscillationConfig(reset_distance_m=0.25, reset_time_s=5.0))
    p0 = Pose2D(0.0, 0.0, 0.0, 0.0)
    ctx = context([0.3, 0.3, 0.3], [0.5, -0.5, 0.0])
    assert np.all(critic.evaluate(ctx).cost == 0.0)
    critic.observe(0.3, 0.5, p0, 0.0)           # turning left
    assert np.all(critic.evaluate(ctx).cost == 0.0)
    critic.observe(0.3, -0.5, p0, 0.05)         # flipped to the right: going back left is now penalised
    c = critic.evaluate(ctx).cost
    assert c[0] == 1.0 and c[1] == 0.0 and c[2] == 0.0
    critic.observe(0.3, -0.4, Pose2D(0.1, 0.1, 0.0, 0.0), 0.1)     # not far enough yet
    assert critic.evaluate(ctx).cost[0] == 1.0
    critic.observe(0.3, -0.4, Pose2D(0.2, 0.3, 0.0, 0.0), 0.2)     # 0.3 m on: cleared
    assert np.all(critic.evaluate(ctx).cost == 0.0)


def test_oscillation_forward_reverse_flip_and_time_reset():
    critic = OscillationCritic(OscillationConfig(reset_time_s=1.0))
    p0 = Pose2D(0.0, 0.0, 0.0, 0.0)
    ctx = context([0.2, -0.2, 0.01], [0.0, 0.0, 0.0])
    critic.observe(0.2, 0.0, p0, 0.0)
    critic.observe(-0.1, 0.0, p0, 0.1)          # forward -> reverse
    c = critic.evaluate(ctx).cost
    assert c[0] == 1.0 and c[1] == 0.0 and c[2] == 0.0       # 0.01 m/s is inside the dead band
    critic.observe(-0.1, 0.0, p0, 1.2)          # stuck in place, but the flip is 1.1 s old
    assert np.all(critic.evaluate(ctx).cost == 0.0)
    critic.observe(0.2, 0.0, p0, 1.3)
    critic.reset()
    assert critic.banned == (0, 0)


def test_path_alignment_kernel_equals_the_numpy_reference():
    rng = np.random.default_rng(4)
    critic = PathAlignmentCritic()
    for path in (((0.0, 0.0), (5.0, 0.0)), ((0.0, 0.0), (1.0, 0.5), (1.2, 2.0), (0.0, 3.0)), ((0.3, 0.1),)):
        v = rng.uniform(-0.3, 1.0, 40)
        w = rng.uniform(-1.5, 1.5, 40)
        ctx = context(v, w, pose=Pose2D(0.0, 0.1, -0.1, rng.uniform(-3, 3)), path=path)
        assert np.allclose(critic.evaluate(ctx).cost, critic.reference(ctx), rtol=1e-12, atol=1e-12)
