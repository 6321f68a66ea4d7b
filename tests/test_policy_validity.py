"""Action validity: each reason on hand-made scenes, and the compiled information gain against a plain numpy
reference (equal), the analytic annulus in an unknown world, and occlusion behind a wall."""
from __future__ import annotations

import math

import numpy as np
import pytest

from runtime.mapping.layers import snapshot_from_tri
from runtime.mapping.snapshot import FREE, OCCUPIED, UNKNOWN, GridGeometry
from runtime.policy.actions import action_table
from runtime.policy.config import PolicyConfig
from runtime.policy.validity import (LETHAL, LOW_GAIN, NOT_FREE, OUTSIDE, REASONS, TOO_CLOSE, UNREACHABLE, VALID,
                                     action_validity, info_gain)

RES = 0.05


def reference_gain(tri: np.ndarray, geo: GridGeometry, goals_xy: np.ndarray, cfg: PolicyConfig) -> np.ndarray:
    """The information gain as the module docstring defines it, in plain numpy: every (goal, ray, sample) cell
    at once, a ray blocked from its first occupied sample on, unknown and out-of-grid samples adding their
    annular-sector area ``d * dth * res``."""
    res = geo.resolution_m
    n = int((cfg.info_range_m - cfg.info_min_range_m) / res) + 1
    d = cfg.info_min_range_m + np.arange(n) * res
    d = d[d <= cfg.info_range_m]
    dth = 2.0 * math.pi / cfg.info_rays
    cos = np.array([math.cos(j * dth) for j in range(cfg.info_rays)])
    sin = np.array([math.sin(j * dth) for j in range(cfg.info_rays)])
    off_x = np.floor(0.5 + d[None, :] * cos[:, None] / res).astype(np.int64)     # (rays, samples)
    off_y = np.floor(0.5 + d[None, :] * sin[:, None] / res).astype(np.int64)
    iy0, ix0 = geo.cells_of(goals_xy)
    iy = iy0[:, None, None] + off_y[None]
    ix = ix0[:, None, None] + off_x[None]
    inside = (iy >= 0) & (ix >= 0) & (iy < geo.height) & (ix < geo.width)
    v = np.full(iy.shape, UNKNOWN, np.uint8)
    v[inside] = tri[iy[inside], ix[inside]]
    blocked = np.cumsum(v == OCCUPIED, axis=2) > 0
    counted = (v != FREE) & (v != OCCUPIED) & ~blocked
    return (counted * (d * dth * res)[None, None, :]).sum(axis=(1, 2))


def _scene(tri, origin=(-4.0, -4.0), robot=(0.0, 0.0), yaw=0.0):
    geo = GridGeometry(RES, origin[0], origin[1], tri.shape[0], tri.shape[1])
    return snapshot_from_tri(tri, geo, robot, yaw)


def _disc(shape, origin, centre, radius):
    iy, ix = np.mgrid[0:shape[0], 0:shape[1]]
    x = origin[0] + (ix + 0.5) * RES
    y = origin[1] + (iy + 0.5) * RES
    return (x - centre[0]) ** 2 + (y - centre[1]) ** 2 < radius ** 2


def _goal_index(table, xy):
    return int(np.argmin(np.hypot(*(table.offsets_m - np.asarray(xy)).T)))


def _reasons_scene(table):
    """Robot at the origin looking along +x in a grid x in [-4, 2.5), y in [-4, 4): known free within 2.5 m
    (unknown beyond, so ring-3 goals inside the grid are not free and those beyond x = 2.5 are outside), a
    post 0.2 m beyond the ring-2 goal nearest straight left (lethal there), a walled pocket around the ring-2
    goal nearest straight behind (free inside, unreachable)."""
    shape, origin = (160, 130), (-4.0, -4.0)
    left, behind = table.offsets_m[_goal_index(table, (0.0, 2.0))], table.offsets_m[_goal_index(table, (-2.0, 0.0))]
    tri = np.full(shape, UNKNOWN, np.uint8)
    tri[_disc(shape, origin, (0, 0), 2.5)] = FREE
    tri[_disc(shape, origin, left * 1.1, 0.08)] = OCCUPIED
    ring = _disc(shape, origin, behind, 0.75) & ~_disc(shape, origin, behind, 0.62)
    tri[ring] = OCCUPIED
    return _scene(tri, origin), left, behind


def test_each_reason_on_a_hand_made_scene():
    table = action_table("rings")
    snap, left_xy, behind_xy = _reasons_scene(table)
    cfg = PolicyConfig(min_goal_distance_m=1.5)                            # ring 1 (1 m) is too close
    v = action_validity(snap, table, cfg)
    r = np.hypot(table.offsets_m[:, 0], table.offsets_m[:, 1])
    ring1, ring2, ring3 = np.isclose(r, 1.0), np.isclose(r, 2.0), np.isclose(r, 3.0)
    assert np.all(v.reason[ring1] == TOO_CLOSE)
    beyond = ring3 & (table.offsets_m[:, 0] >= 2.5 + RES)                  # x past the grid's edge
    assert beyond.sum() >= 3 and np.all(v.reason[beyond] == OUTSIDE)
    assert np.all(v.reason[ring3 & (table.offsets_m[:, 0] < 2.45)] == NOT_FREE)   # in unknown space
    left = _goal_index(table, (0.0, 2.0))
    behind = _goal_index(table, (-2.0, 0.0))
    assert v.reason[left] == LETHAL
    assert v.reason[behind] == UNREACHABLE
    others = (ring2 & (np.hypot(*(table.offsets_m - left_xy).T) > 0.8)
              & (np.hypot(*(table.offsets_m - behind_xy).T) > 1.0))               # clear of the post and the pocket
    assert others.sum() >= 18
    assert np.all(v.reason[others] == VALID)                               # free, reachable, seeing unknown
    assert np.all(v.gain_m2[others] >= cfg.min_info_gain_m2)
    assert not np.any(v.mask & ~ring2)                                     # the only valid ring is ring 2
    assert v.reasons()[left] == "lethal" and v.reasons()[behind] == "unreachable" and REASONS[VALID] == ""
    assert np.all(v.gain_m2[ring1 | (ring3 & ~np.isin(v.reason, [VALID]))] == 0.0)   # not looked at


def test_low_gain_in_a_fully_known_closed_room():
    """Every goal inside a known room sees no unknown: low_gain (walls stop the rays before the unknown)."""
    shape, origin = (160, 160), (-4.0, -4.0)
    tri = np.full(shape, UNKNOWN, np.uint8)
    tri[10:150, 10:150] = OCCUPIED
    tri[14:146, 14:146] = FREE                                             # 6.6 m room, 20 cm walls
    snap = _scene(tri, origin)
    v = action_validity(snap, action_table("rings"), PolicyConfig())
    r = np.hypot(*action_table("rings").offsets_m.T)
    assert np.all(v.reason[r < 2.5] == LOW_GAIN)
    assert np.all(v.gain_m2[r < 2.5] == 0.0)
    assert not v.mask.any()
    v = action_validity(snap, action_table("rings"), PolicyConfig(min_info_gain_m2=0.0))
    assert np.all(v.reason[r < 2.5] == VALID)                              # the rule is the gain threshold


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("rays, r_min, r_max", [(24, 0.3, 4.0), (16, 0.0, 2.5), (37, 0.45, 3.3)])
def test_compiled_gain_equals_the_numpy_reference(seed, rays, r_min, r_max):
    rng = np.random.default_rng(seed)
    shape = (120, 150)
    tri = rng.choice(np.array([FREE, UNKNOWN, OCCUPIED], np.uint8), size=shape, p=[0.7, 0.25, 0.05])
    geo = GridGeometry(RES, -1.3, 2.1, *shape)
    snap = snapshot_from_tri(tri, geo, (2.0, 5.0), 0.0)
    cfg = PolicyConfig(info_rays=rays, info_min_range_m=r_min, info_range_m=r_max)
    goals = np.stack([rng.uniform(-2.0, 7.0, 300), rng.uniform(1.0, 9.0, 300)], axis=1)   # edges and outside
    ours = info_gain(snap, goals, cfg)
    ref = reference_gain(tri, geo, goals, cfg)
    np.testing.assert_allclose(ours, ref, rtol=1e-12, atol=1e-12)
    assert ours.max() > 1.0 and (ours < ref.max()).any()                   # neither trivial nor constant


def test_gain_in_an_unknown_world_is_the_sensor_annulus():
    tri = np.full((200, 200), UNKNOWN, np.uint8)
    geo = GridGeometry(RES, -5.0, -5.0, 200, 200)
    snap = snapshot_from_tri(tri, geo, (0.0, 0.0), 0.0)
    cfg = PolicyConfig()
    gain = info_gain(snap, np.array([[0.0, 0.0], [4.0, 4.0]]), cfg)       # the second one's disc leaves the grid
    annulus = math.pi * (cfg.info_range_m ** 2 - cfg.info_min_range_m ** 2)
    # midpoint samples from r_min to r_max cover [r_min - res/2, r_max + res/2]
    samples = math.pi * ((cfg.info_range_m + RES / 2) ** 2 - (cfg.info_min_range_m - RES / 2) ** 2)
    assert gain[0] == pytest.approx(samples, rel=1e-9)
    assert gain[0] == pytest.approx(annulus, rel=0.02)
    assert gain[1] == pytest.approx(gain[0], rel=1e-12)                    # outside the grid counts as unknown


def test_gain_behind_a_wall_is_smaller():
    tri = np.full((200, 200), UNKNOWN, np.uint8)
    tri[:, :100] = FREE                                                    # known free on the left half
    geo = GridGeometry(RES, -5.0, -5.0, 200, 200)
    open_snap = snapshot_from_tri(tri, geo, (-2.0, 0.0), 0.0)
    walled = tri.copy()
    walled[:, 96:98] = OCCUPIED                                            # a wall at x = -0.2 m, across the map
    wall_snap = snapshot_from_tri(walled, geo, (-2.0, 0.0), 0.0)
    goal = np.array([[-1.0, 0.0]])
    g_open, g_wall = info_gain(open_snap, goal, PolicyConfig())[0], info_gain(wall_snap, goal, PolicyConfig())[0]
    assert g_open > 10.0
    assert g_wall < 0.05 * g_open                                          # the wall hides the unknown half
    assert g_wall == pytest.approx(reference_gain(walled, geo, goal, PolicyConfig())[0], rel=1e-12)
