"""Timing helpers for ``hexplore bench latency`` (they print nothing).

``rescue_ms`` is one full rescue decision of ours (morphology, frontier cells, groups, Mean-Shift, greedy choice
through the goal adapter); ``explore_lite_ms`` one ``makePlan`` of the explore_lite baseline (its whole-free-space
search, costs, blacklist, the adapter) on the same snapshot. Both run with every library on one thread
(``single_thread``). ``bench_decisions`` times both in one run: in blocks (all of one, then the other; each with
warm caches) or interleaved (call by call, robust to load that drifts during the run, each call seeing the
other's cache footprint). The wall clock is read here, in the app layer, never inside a stage.
"""
from __future__ import annotations

import time
from contextlib import contextmanager
from typing import Callable, Iterator

import cv2
import numpy as np

from runtime.mapping.snapshot import MapSnapshot
from runtime.explore.config import ExploreConfig
from runtime.explore.explore_lite import ExploreLiteExplorer
from runtime.explore.frontier import FrontierExplorer


@contextmanager
def single_thread() -> Iterator[None]:
    """OpenCV and every BLAS/OpenMP pool on one thread for the duration."""
    from threadpoolctl import threadpool_limits
    before = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        with threadpool_limits(limits=1):
            yield
    finally:
        cv2.setNumThreads(before)


def _timed(fn: Callable[[], object]) -> float:
    t0 = time.perf_counter()
    fn()
    return (time.perf_counter() - t0) * 1e3


def rescue_call(snapshot: MapSnapshot, config: ExploreConfig | None = None) -> Callable[[], object]:
    explorer = FrontierExplorer(config)
    return lambda: explorer.decide(snapshot, 0.0)


def explore_lite_call(snapshot: MapSnapshot, config: ExploreConfig | None = None) -> Callable[[], object]:
    explorer = ExploreLiteExplorer(config)
    return lambda: explorer.decide(snapshot, 0.0)


def bench_decisions(snapshot: MapSnapshot, reps: int = 200, warmup: int = 20, config: ExploreConfig | None = None,
                    interleave: bool = False) -> dict[str, np.ndarray]:
    """{"rescue_ms": (reps,), "explore_lite_ms": (reps,)} milliseconds per decision."""
    calls = {"rescue_ms": rescue_call(snapshot, config), "explore_lite_ms": explore_lite_call(snapshot, config)}
    out: dict[str, list[float]] = {k: [] for k in calls}
    with single_thread():
        for fn in calls.values():
            for _ in range(warmup):
                fn()
        if interleave:
            for _ in range(reps):
                for name, fn in calls.items():
                    out[name].append(_timed(fn))
        else:
            for name, fn in calls.items():
                out[name] = [_timed(fn) for _ in range(reps)]
    return {k: np.asarray(v) for k, v in out.items()}


def bench_rescue(snapshot: MapSnapshot, reps: int = 200, warmup: int = 20,
                 config: ExploreConfig | None = None) -> np.ndarray:
    fn = rescue_call(snapshot, config)
    with single_thread():
        for _ in range(warmup):
            fn()
        return np.array([_timed(fn) for _ in range(reps)])


def bench_explore_lite(snapshot: MapSnapshot, reps: int = 200, warmup: int = 20,
                       config: ExploreConfig | None = None) -> np.ndarray:
    fn = explore_lite_call(snapshot, config)
    with single_thread():
        for _ in range(warmup):
            fn()
        return np.array([_timed(fn) for _ in range(reps)])


def frontier_cell_count(snapshot: MapSnapshot) -> int:
    """Frontier cells of a scene as the bench states them (free cells next to unknown ones, 8-neighbourhood)."""
    from runtime.mapping.snapshot import FREE, UNKNOWN
    near = cv2.dilate(cv2.compare(snapshot.tri, UNKNOWN, cv2.CMP_EQ), np.ones((3, 3), np.uint8))
    return int(cv2.countNonZero(cv2.bitwise_and(cv2.compare(snapshot.tri, FREE, cv2.CMP_EQ), near)))
