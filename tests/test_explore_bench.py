"""The timing helpers ``hexplore bench latency`` calls: they run the real decisions and return one figure per
repetition (no timing is asserted here: speed is measured by the benchmark, not by tests)."""
from __future__ import annotations

import cv2
import numpy as np

from test_explore_scenes import load

from runtime.explore import warm_up
from runtime.bench.explore import (bench_decisions, bench_explore_lite, bench_rescue, explore_lite_call,
                                   frontier_cell_count, rescue_call, single_thread)
from runtime.messages import Goal


def test_decision_calls_produce_goals_and_timings():
    snap = load("rooms_b")
    assert isinstance(rescue_call(snap)(), Goal) and isinstance(explore_lite_call(snap)(), Goal)
    for interleave in (False, True):
        out = bench_decisions(snap, reps=5, warmup=1, interleave=interleave)
        assert set(out) == {"rescue_ms", "explore_lite_ms"}
        assert all(v.shape == (5,) and np.all(np.isfinite(v)) and np.all(v > 0) for v in out.values())
    assert bench_rescue(snap, 3, 1).shape == (3,) and bench_explore_lite(snap, 3, 1).shape == (3,)


def test_single_thread_restores_opencv_threads():
    before = cv2.getNumThreads()
    with single_thread():
        assert cv2.getNumThreads() == 1
    assert cv2.getNumThreads() == before


def test_frontier_cell_count_counts_free_cells_next_to_unknown():
    snap = load("rooms_a")
    tri = snap.tri
    free = tri == 254
    unk = np.pad(tri == 205, 1)
    near = np.zeros_like(free)
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            near |= unk[1 + dy:1 + dy + tri.shape[0], 1 + dx:1 + dx + tri.shape[1]]
    assert frontier_cell_count(snap) == int(np.count_nonzero(free & near)) > 0


def test_warm_up_runs_every_explorer():
    assert warm_up() >= 0.0
