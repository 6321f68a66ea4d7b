"""The hit-point memory the controller's footprint test reads: median of three, the ring, immutable snapshots."""
from __future__ import annotations

import numpy as np

from runtime.mapping.hits import HitMemory, HitMemoryConfig, median_ranges


def test_median_of_three_equals_numpy_where_one_surface():
    rng = np.random.default_rng(3)
    r = rng.uniform(1.0, 1.06, 500)
    hit = rng.random(500) < 0.9
    trio = np.stack((np.roll(r, 1), r, np.roll(r, -1)))
    one = hit & np.roll(hit, 1) & np.roll(hit, -1) & (trio.max(axis=0) - trio.min(axis=0) <= 0.03)
    assert np.array_equal(median_ranges(r, hit, 0.03), np.where(one, np.median(trio, axis=0), r))
    assert one.any() and (~one).any()                       # both branches are exercised


def _scan(memory: HitMemory, r_m: float, n: int = 90) -> None:
    a = np.linspace(-np.pi, np.pi, n, endpoint=False)
    memory.add(np.zeros(n), np.zeros(n), a, np.full(n, r_m), np.ones(n, bool))


def test_the_ring_keeps_the_last_revolutions_and_far_returns_are_dropped():
    memory = HitMemory(HitMemoryConfig(memory_revolutions=3, keep_radius_m=3.0), hit_offset_m=0.03)
    for k in range(5):
        _scan(memory, 1.0 + 0.1 * k)
    pts = memory.points(0.0, 0.0)
    assert sorted(set(pts.rev.tolist())) == [2, 3, 4] and len(pts) == 3 * 90
    assert np.allclose(np.hypot(*pts.mark_xy_m.T) - np.hypot(*pts.xy_m.T), 0.03)
    _scan(memory, 3.5)                                       # beyond keep_radius_m: nothing of it is kept
    assert sorted(set(memory.points(0.0, 0.0).rev.tolist())) == [3, 4]


def test_a_snapshot_keeps_its_points_while_the_memory_moves_on():
    memory = HitMemory(HitMemoryConfig(memory_revolutions=2))
    _scan(memory, 1.0)
    held = memory.points(0.0, 0.0)
    before = held.xy_m.copy()
    for _ in range(3):
        _scan(memory, 2.0)
    assert np.array_equal(held.xy_m, before) and set(held.rev.tolist()) == {0}
