"""Reachability equals the known path distance on small grids and a brute-force Dijkstra on random ones; the 2x2
blocks keep the fine grid's connectivity exactly (squeezes included, unknown slivers never bridged)."""
from __future__ import annotations

import heapq
import math

import numpy as np
import pytest

from runtime.mapping.layers import reach_seeds
from runtime.mapping.reachability import DIAG_UNITS, ORTH_UNITS, Reachability, reach_field
from runtime.mapping.snapshot import GridGeometry

RES = 0.05


def dijkstra_reference(passable: np.ndarray, src: tuple[int, int]) -> np.ndarray:
    """Textbook heap Dijkstra, same moves (8-connected, diagonal squeezes allowed), exact sqrt(2) diagonals."""
    h, w = passable.shape
    dist = np.full((h, w), np.inf)
    dist[src] = 0.0
    heap = [(0.0, src)]
    while heap:
        d, (y, x) = heapq.heappop(heap)
        if d > dist[y, x]:
            continue
        for dy in (-1, 0, 1):
            for dx in (-1, 0, 1):
                if dy == dx == 0:
                    continue
                ny, nx = y + dy, x + dx
                if not (0 <= ny < h and 0 <= nx < w) or not passable[ny, nx]:
                    continue
                nd = d + (math.sqrt(2.0) if dy and dx else 1.0)
                if nd < dist[ny, nx]:
                    dist[ny, nx] = nd
                    heapq.heappush(heap, (nd, (ny, nx)))
    return dist * RES


def test_straight_corridor_is_exact():
    passable = np.zeros((5, 50), dtype=bool)
    passable[2, :] = True
    r = reach_field(passable, (2, 0), RES)
    np.testing.assert_allclose(r[2], np.arange(50) * RES, rtol=1e-6)
    assert np.isinf(r[[0, 1, 3, 4]]).all()


def test_diagonal_is_within_the_unit_approximation():
    passable = np.ones((30, 30), dtype=bool)
    r = reach_field(passable, (0, 0), RES)
    true = 29 * math.sqrt(2) * RES
    assert r[29, 29] == pytest.approx(29 * DIAG_UNITS / ORTH_UNITS * RES, rel=1e-6)
    assert abs(r[29, 29] - true) / true < 0.002


def test_wall_with_a_gap_forces_the_detour():
    passable = np.ones((21, 21), dtype=bool)
    passable[:, 10] = False
    passable[20, 10] = True          # the only way across is the gap at the top row
    r = reach_field(passable, (10, 0), RES)
    ref = dijkstra_reference(passable, (10, 0))
    np.testing.assert_allclose(r[np.isfinite(ref)], ref[np.isfinite(ref)], rtol=0.003)
    assert r[10, 20] > 20 * RES * 1.2          # longer than the straight line through the wall


def test_a_diagonal_squeeze_connects_at_both_block_sizes():
    passable = np.zeros((6, 6), dtype=bool)
    passable[1, 1] = passable[2, 2] = True     # touching at one corner only (2, 2 is in the next 2x2 block)
    passable[3, 3] = passable[4, 4] = True
    for k in (1, 2):
        r = reach_field(passable, (1, 1), RES, coarsen=k)
        assert np.isfinite(r[[1, 2, 3, 4], [1, 2, 3, 4]]).all(), k


def test_coarse_blocks_never_bridge_a_gap_the_fine_grid_has():
    # two passable cells in side-by-side blocks but not adjacent: (0, 0) | (0, 3), with (0, 1) and (0, 2) blocked
    passable = np.zeros((2, 4), dtype=bool)
    passable[0, 0] = passable[0, 3] = True
    assert np.isinf(reach_field(passable, (0, 0), RES, coarsen=2)[0, 3])
    # ... and diagonal blocks that share a corner whose cells are not both passable
    passable = np.zeros((4, 4), dtype=bool)
    passable[0, 0] = passable[1, 0] = passable[2, 2] = passable[3, 3] = True      # (1, 1) and (2, 2): no
    assert np.isinf(reach_field(passable, (0, 0), RES, coarsen=2)[3, 3])


def test_coarse_connectivity_is_exactly_the_fine_connectivity_on_random_grids():
    import cv2
    rng = np.random.default_rng(5)
    for trial in range(20):
        passable = rng.random((37, 41)) > rng.uniform(0.35, 0.6)    # odd sizes: partial blocks at the edges
        ys, xs = np.nonzero(passable)
        src = (int(ys[0]), int(xs[0]))
        _, labels = cv2.connectedComponents(passable.view(np.uint8), connectivity=8)
        want = labels == labels[src]
        for k in (1, 2):
            got = np.isfinite(reach_field(passable, src, RES, coarsen=k))
            np.testing.assert_array_equal(got, want, err_msg=f"trial {trial} coarsen {k}")


def test_larger_blocks_are_refused():
    with pytest.raises(ValueError, match="1 or 2"):
        Reachability(3)


def test_random_grids_match_reference():
    rng = np.random.default_rng(11)
    for _ in range(5):
        passable = rng.random((40, 50)) > 0.3
        passable[20, 25] = True
        r = reach_field(passable, (20, 25), RES)
        ref = dijkstra_reference(passable, (20, 25))
        np.testing.assert_array_equal(np.isfinite(r), np.isfinite(ref))
        fin = np.isfinite(ref)
        np.testing.assert_allclose(r[fin], ref[fin], rtol=0.003, atol=1e-6)


def test_impassable_source_reaches_nothing_and_buffers_are_reused():
    passable = np.ones((10, 10), dtype=bool)
    passable[5, 5] = False
    solver = Reachability()
    assert np.isinf(solver.field(passable, [(5, 5, 0.0)], RES)).all()
    again = solver.field(passable, [(0, 0, 0.0)], RES)
    assert again[0, 0] == 0.0 and np.isfinite(again).sum() == 99


def test_queue_overflow_grows_and_stays_exact(monkeypatch):
    import runtime.mapping.reachability as reach_mod
    monkeypatch.setattr(reach_mod, "_QUEUE_BITS", 4)     # 16 pending entries: an open 30x30 field overflows
    passable = np.ones((30, 30), dtype=bool)
    r = reach_mod.Reachability().field(passable, [(15, 15, 0.0)], RES)
    assert np.isfinite(r).all()
    assert r[15, 0] == pytest.approx(15 * RES, rel=1e-6)


def test_seed_moves_to_the_nearest_passable_cell():
    geo = GridGeometry(RES, 0.0, 0.0, 20, 20)
    passable = np.zeros((20, 20), dtype=bool)
    passable[10, 13] = True                    # 3 cells right of the robot's cell (10, 10)
    seeds = reach_seeds(passable, geo, (0.525, 0.525), 0.35)
    assert seeds[0][:2] == (10, 13) and seeds[0][2] == pytest.approx(0.15)
    assert reach_seeds(passable, geo, (0.525, 0.525), 0.1) == []


def test_coarse_blocks_agree_with_the_exact_field_on_an_inflated_map():
    from runtime.mapping.inflation import InflationRadii, PlanningLayers
    from runtime.mapping.mapio import FREE, OCCUPIED
    from runtime.robot import RobotGeometry
    rng = np.random.default_rng(4)
    tri = np.full((160, 200), FREE, dtype=np.uint8)
    tri[0, :] = tri[-1, :] = tri[:, 0] = tri[:, -1] = OCCUPIED
    for _ in range(12):                                  # box obstacles
        y, x = rng.integers(10, 150), rng.integers(10, 190)
        tri[y:y + rng.integers(2, 15), x:x + rng.integers(2, 15)] = OCCUPIED
    tri[80, 20:120] = OCCUPIED                            # a wall with a door 0.8 m wide
    tri[80, 60:76] = FREE
    passable = PlanningLayers(tri, RES, InflationRadii.of(RobotGeometry(), 0.02)).passable
    src = (40, 40)
    exact = reach_field(passable, src, RES)
    coarse = reach_field(passable, src, RES, coarsen=2)
    assert np.isfinite(exact[120, 40])                   # through the door
    np.testing.assert_array_equal(np.isfinite(coarse), np.isfinite(exact))
    fin = np.isfinite(exact)
    assert np.abs(coarse[fin] - exact[fin]).max() <= 0.15
    assert np.isinf(coarse[~passable]).all()


def test_incremental_block_updates_equal_a_rebuild():
    # the map stage changes passable cells in a box and tells the solver; the blocks' cell masks and the steps of
    # the blocks around the box must follow, at both block sizes and with boxes on odd cells
    rng = np.random.default_rng(9)
    for k in (1, 2):
        passable = rng.random((45, 53)) > 0.4
        solver = Reachability(k)
        solver.rebuild(passable)
        for _ in range(15):
            y0, x0 = rng.integers(0, 40), rng.integers(0, 48)
            y1, x1 = y0 + rng.integers(1, 6), x0 + rng.integers(1, 6)
            passable[y0:y1, x0:x1] = rng.random((y1 - y0, x1 - x0)) > 0.4
            solver.update(passable, y0, y1, x0, x1)
            ys, xs = np.nonzero(passable)
            seed = [(int(ys[0]), int(xs[0]), 0.0)]
            np.testing.assert_array_equal(solver.field(passable, seed, RES), Reachability(k).field(passable, seed, RES))
