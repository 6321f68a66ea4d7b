"""The compiled control paths equal what they replaced, bit for bit: a lock-step run must repeat its trajectory.

References: tests/control_reference.py (the kernels before the speed work, verbatim) and the numpy ``reference``
methods the critics keep. Inputs are random but seeded, and include the edge cases (exact zeros, grid-aligned
poses, empty windows, rows longer than numpy's 128-value pairwise block).
"""
from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

import control_reference as ref
from runtime.control import footprint as F
from runtime.control.controller import DwaController
from runtime.control.critics import CriticContext, InflationCritic, ObstacleClearanceCritic, PathAlignmentCritic
from runtime.control.critics.path_alignment import _decimate
from runtime.control.dwa import sample_velocities, velocity_window
from runtime.control.local_path import DensePath, LocalPath, resample
from runtime.control.ramp import RampedTrajectoryGenerator
from runtime.control.rowmean import pairwise_sum, row_mean
from runtime.mapping.layers import snapshot_from_tri
from runtime.mapping.snapshot import FREE, OCCUPIED, UNKNOWN, GridGeometry
from runtime.messages import Path, Pose2D
from runtime.robot import RobotGeometry

ROBOT = RobotGeometry()
RNG_SEED = 20251213


@pytest.fixture
def exact_opencv():
    """OpenCV's own distance transform (its IPP path is neither exact nor repeatable: opencv/opencv#24082)."""
    was = cv2.ipp.useIPP()
    cv2.ipp.setUseIPP(False)
    yield
    cv2.ipp.setUseIPP(was)


def _velocities(rng):
    v0, w0 = rng.uniform(-0.4, 1.1), rng.uniform(-1.6, 1.6)
    v0 = 0.0 if rng.random() < 0.2 else v0
    w0 = 0.0 if rng.random() < 0.2 else w0
    return v0, w0


def test_sampled_candidates_are_the_same():
    rng = np.random.default_rng(RNG_SEED)
    for _ in range(500):
        v0, w0 = _velocities(rng)
        window = velocity_window(ROBOT, v0, w0, float(rng.choice([0.05, 0.5, 1.0])))
        n_v, n_w = int(rng.integers(2, 12)), int(rng.integers(2, 22))
        got, want = sample_velocities(window, n_v, n_w, (v0, w0)), ref.sample_velocities(window, n_v, n_w, (v0, w0))
        assert all(np.array_equal(g, w_) and g.dtype == w_.dtype for g, w_ in zip(got, want))
    nan_window = velocity_window(ROBOT, 0.2, 0.1, 0.5)
    got = sample_velocities(nan_window, 9, 15, (float("nan"), 0.1))          # non-finite: the numpy path
    assert np.array_equal(got[0], ref.sample_velocities(nan_window, 9, 15, (float("nan"), 0.1))[0])


@pytest.mark.parametrize("horizon_s,spacing_m", [(1.5, 0.05), (1.0, 0.1), (3.0, 0.5), (1.5, 0.02)])
def test_ramped_rollouts_are_the_same(horizon_s, spacing_m):
    rng = np.random.default_rng(RNG_SEED)
    gen = RampedTrajectoryGenerator(ROBOT, horizon_s, spacing_m)
    for _ in range(40):
        v0, w0 = _velocities(rng)
        v, w = ref.sample_velocities(velocity_window(ROBOT, v0, w0, 0.5), 9, 15, (v0, w0))
        pose = Pose2D(0.0, rng.uniform(-5, 5), rng.uniform(-5, 5), rng.uniform(-3.2, 3.2))
        got = gen.rollouts(pose, (v0, w0), v, w)
        want = [np.empty_like(got.x_m) for _ in range(3)]
        ref._ramped(pose.x_m, pose.y_m, pose.yaw_rad, v0, w0, v, w, got.t_s, ROBOT.max_accel_mps2,
                    ROBOT.max_decel_mps2, ROBOT.max_alpha_radps2, *want)
        for g, w_ in zip((got.x_m, got.y_m, got.yaw_rad), want):
            assert np.array_equal(g, w_)


def _scene(rng, shape=(90, 110), wall_fraction=0.04):
    tri = np.full(shape, FREE, np.uint8)
    tri[rng.random(shape) < wall_fraction] = OCCUPIED
    tri[rng.random(shape) < 0.03] = UNKNOWN
    tri[:, :3] = OCCUPIED
    tri[20:24, 30:80] = OCCUPIED
    return snapshot_from_tri(tri, GridGeometry(0.05, -1.0, -2.0, *shape), (1.0, 0.0), 0.0)


def test_obstacle_window_equals_the_numpy_and_opencv_build(exact_opencv):
    rng = np.random.default_rng(RNG_SEED)
    for trial in range(6):
        snap = _scene(rng, wall_fraction=[0.0, 0.002, 0.04, 0.3][trial % 4])
        for _ in range(8):
            x, y = rng.uniform(-2.0, 5.0), rng.uniform(-3.0, 3.0)       # some windows reach past the map
            radius, unknown = float(rng.uniform(0.3, 2.6)), bool(rng.random() < 0.3)
            win = F.ObstacleWindow.around(snap, x, y, radius, unknown)
            occ, cost, nxt, dist = ref.around(snap, x, y, radius, unknown)
            assert np.array_equal(win.occ, occ) and np.array_equal(win.cost, cost)
            assert np.array_equal(win.next_occ, nxt) and np.array_equal(win.dist_m, dist)
            assert win.dist_m.dtype == np.float32


def test_distance_transform_is_the_exact_rounded_distance():
    rng = np.random.default_rng(RNG_SEED)
    for _ in range(60):
        h, w = (int(n) for n in rng.integers(1, 30, 2))
        occ = (rng.random((h, w)) < rng.choice([0.01, 0.1, 0.6])).astype(np.uint8)
        if not occ.any():
            continue
        dist = np.empty(occ.shape, np.float32)
        F._distance_transform(occ, np.float32(1.0), dist)
        ys, xs = np.nonzero(occ)
        gy, gx = np.indices(occ.shape)
        d2 = ((gy[..., None] - ys) ** 2 + (gx[..., None] - xs) ** 2).min(axis=-1)
        assert np.array_equal(dist, np.sqrt(d2).astype(np.float32))


def test_rotation_circles_are_the_same_as_the_two_step_test():
    rng = np.random.default_rng(RNG_SEED)
    snap = _scene(rng)
    win = F.ObstacleWindow.around(snap, 1.5, 0.5, 2.0)
    for radius in (0.42, 0.44, 0.3):
        xs = rng.uniform(-0.8, 3.8, 400)
        ys = rng.uniform(-1.6, 2.6, 400)
        xs[:50] = np.round(xs[:50] / 0.025) * 0.025                   # on cell edges and centres
        far = win.far_from_obstacles(xs, ys, radius)
        want = np.array([not f and not win.circle_clear(float(x), float(y), radius) for f, x, y in zip(far, xs, ys)])
        assert np.array_equal(win.circles_blocked(xs, ys, radius), want)


@pytest.mark.parametrize("n", [1, 5, 7, 8, 9, 47, 64, 127, 128, 129, 200, 257, 1000, 4097])
def test_row_mean_is_numpy_mean(n):
    rng = np.random.default_rng(n)
    a = rng.standard_normal(n) * 10.0 ** rng.uniform(-4, 4, n)
    assert pairwise_sum(a, 0, n) == a.sum()
    assert row_mean(a, n) == a.mean()


def _context(rng, k=150):
    pose = Pose2D(0.0, 0.0, 0.0, 0.3)
    rollouts = RampedTrajectoryGenerator(ROBOT, 1.5, 0.05).rollouts(pose, (0.4, 0.2), rng.uniform(0, 1, k),
                                                                     rng.uniform(-1, 1, k))
    shape = rollouts.x_m.shape
    dist = rng.uniform(0.0, 0.8, shape)
    dist[rng.random(shape) < 0.1] = 0.0                         # colliding poses
    cost = rng.integers(0, 253, shape).astype(np.uint8)
    cost[rng.random(shape) < 0.1] = 254                         # lethal
    cost[rng.random(shape) < 0.05] = 255                        # unknown
    path = np.column_stack((np.linspace(0, 3, 40), 0.3 * np.sin(np.linspace(0, 3, 40))))
    local = DensePath(resample(path, 0.05)).local(0.0, 0.0, 1.5, 0.05)
    return CriticContext(rollouts=rollouts, pose=pose, velocity=(0.4, 0.2), obstacle_dist_m=dist, local_path=local,
                         robot=ROBOT, now_s=0.0, pose_cost=cost)


@pytest.mark.parametrize("critic", [ObstacleClearanceCritic(), InflationCritic()], ids=lambda c: c.name)
def test_mean_critics_equal_their_numpy_reference(critic):
    rng = np.random.default_rng(RNG_SEED)
    for _ in range(20):
        ctx = _context(rng)
        assert np.array_equal(critic.evaluate(ctx).cost, critic.reference(ctx))


def test_path_alignment_equals_the_original_kernel():
    rng = np.random.default_rng(RNG_SEED)
    critic = PathAlignmentCritic()
    for _ in range(20):
        ctx = _context(rng)
        r = ctx.rollouts
        idx = np.unique(np.linspace(0, r.t_s.shape[0] - 1, critic.config.samples).round().astype(np.int64))
        pts = np.ascontiguousarray(ctx.local_path.points)
        seg = np.ascontiguousarray(_decimate(pts, ctx.local_path.spacing_m))
        ahead = int(np.ceil(critic.config.heading_lookahead_m / ctx.local_path.spacing_m))
        dist, heading = np.empty(len(r)), np.empty(len(r))
        ref._align(r.x_m, r.y_m, r.yaw_rad, idx, seg, pts, ahead, 0.10, dist, heading)
        want = dist / critic.config.distance_norm_m + critic.config.heading_weight * heading / np.pi
        assert np.array_equal(critic.evaluate(ctx).cost, want)


def test_the_kept_dense_path_gives_the_same_local_path():
    rng = np.random.default_rng(RNG_SEED)
    for n in (1, 2, 3, 40, 400):
        xy = np.cumsum(rng.uniform(-0.3, 0.5, (n, 2)), axis=0)
        dense = resample(xy, 0.05)
        kept = DensePath(dense)
        for _ in range(10):
            x, y = rng.uniform(-1, 8, 2)
            got, want = kept.local(x, y, 1.5, 0.05), LocalPath.from_dense(dense, x, y, 1.5, 0.05)
            for name in ("points", "headings", "carrot", "goal"):
                assert np.array_equal(getattr(got, name), getattr(want, name)), name
            assert (got.remaining_m, got.offset_m, got.spacing_m) == (want.remaining_m, want.offset_m, want.spacing_m)


def test_a_controller_cycle_repeats_exactly():
    """Two controllers on the same inputs choose the same command with the same costs (no hidden state, no
    run-to-run noise such as OpenCV's IPP distance transform had)."""
    rng = np.random.default_rng(RNG_SEED)
    snap = _scene(rng, wall_fraction=0.01)
    path = np.column_stack((np.linspace(1.0, 3.5, 30), np.linspace(0.0, 1.0, 30)))
    plan = Path(0.0, path)
    a, b = DwaController(ROBOT), DwaController(ROBOT)
    for step in range(10):
        pose = Pose2D(0.05 * step, 1.0 + 0.02 * step, 0.01 * step, 0.3)
        ca, da = a.step(snap, pose, (0.3, 0.1), plan, 0.05 * step)
        cb, db = b.step(snap, pose, (0.3, 0.1), plan, 0.05 * step)
        assert (ca.v_mps, ca.omega_radps) == (cb.v_mps, cb.omega_radps)
        assert np.array_equal(da.total_cost, db.total_cost) and da.status == db.status


def test_goal_and_speed_critics_equal_their_numpy_reference():
    from runtime.control.critics import ForwardPreferenceCritic, GoalDistanceCritic
    rng = np.random.default_rng(RNG_SEED)
    for i in range(30):
        ctx = _context(rng)
        if i % 3 == 0:                                  # reversing candidates and a pose facing away
            ctx = CriticContext(**{**ctx.__dict__, "rollouts": RampedTrajectoryGenerator(ROBOT, 1.5, 0.05).rollouts(
                Pose2D(0.0, 0.2, -0.1, 3.0), (-0.1, 0.0), rng.uniform(-0.3, 1.0, 60), rng.uniform(-1.5, 1.5, 60)),
                "start_dist_m": float(rng.uniform(0.2, 0.6))})
        for critic in (GoalDistanceCritic(), ForwardPreferenceCritic()):
            assert np.array_equal(critic.evaluate(ctx).cost, critic.reference(ctx)), critic.name
