"""Reachability: path distance (m) from the robot over passable cells (FREE and not lethal), inf elsewhere.

Exact 8-connected Dijkstra in numba. With only two edge weights (orthogonal 12 units, diagonal 17 units, so
diagonal/orthogonal = 1.4167 vs sqrt(2): at most 0.2 % long) Dijkstra needs no heap: two FIFO queues, one per
weight, each stay sorted by distance because cells leave in distance order, so popping the smaller head is exact
(a two-bucket Dial's algorithm). Each cell is settled once and every operation is O(1); the queues are circular
buffers reused between calls, so a call allocates only its output array.

A diagonal step is allowed only when both orthogonal cells beside it are passable (no corner cutting), so a
finite reach is a path under either planner convention.

numba, not OpenCV: OpenCV has no geodesic distance transform over a mask, and the loop is hot and simple.
"""
from __future__ import annotations

import math

import numba
import numpy as np

ORTH_UNITS = 12
DIAG_UNITS = 17
_QUEUE_BITS = 18          # 262,144 pending entries per queue; grown (and the call repeated) if a wavefront exceeds it


@numba.njit(cache=True, nogil=True)
def _dijkstra(passable, seed_iy, seed_ix, seed_units, reach, order, q_cell, q_dist, mask):  # pragma: no cover
    """Fill ``reach`` (inf on entry) with distances in units; return the settled count, or -1 on queue overflow.
    ``order`` receives the settled cells (flat indices) in settling order."""
    h, w = passable.shape
    flat = passable.ravel()
    out = reach.ravel()
    # queue 0 = orthogonal steps (and seeds), queue 1 = diagonal steps; head/tail are monotone counters
    h0 = 0
    t0 = 0
    h1 = 0
    t1 = 0
    for k in range(seed_iy.shape[0]):
        c = seed_iy[k] * w + seed_ix[k]
        if seed_units[k] < out[c]:
            out[c] = seed_units[k]
            q_cell[0, t0 & mask] = c
            q_dist[0, t0 & mask] = seed_units[k]
            t0 += 1
    n = 0
    while h0 < t0 or h1 < t1:
        if t0 - h0 > mask or t1 - h1 > mask:
            return -1
        if h1 >= t1 or (h0 < t0 and q_dist[0, h0 & mask] <= q_dist[1, h1 & mask]):
            c = q_cell[0, h0 & mask]
            d = q_dist[0, h0 & mask]
            h0 += 1
        else:
            c = q_cell[1, h1 & mask]
            d = q_dist[1, h1 & mask]
            h1 += 1
        if d > out[c]:
            continue                      # a stale entry: the cell was settled closer
        order[n] = c
        n += 1
        iy = c // w
        ix = c - iy * w
        left = ix > 0 and flat[c - 1]
        right = ix < w - 1 and flat[c + 1]
        down = iy > 0 and flat[c - w]
        up = iy < h - 1 and flat[c + w]
        dn = d + 12
        if left and dn < out[c - 1]:
            out[c - 1] = dn
            q_cell[0, t0 & mask] = c - 1
            q_dist[0, t0 & mask] = dn
            t0 += 1
        if right and dn < out[c + 1]:
            out[c + 1] = dn
            q_cell[0, t0 & mask] = c + 1
            q_dist[0, t0 & mask] = dn
            t0 += 1
        if down and dn < out[c - w]:
            out[c - w] = dn
            q_cell[0, t0 & mask] = c - w
            q_dist[0, t0 & mask] = dn
            t0 += 1
        if up and dn < out[c + w]:
            out[c + w] = dn
            q_cell[0, t0 & mask] = c + w
            q_dist[0, t0 & mask] = dn
            t0 += 1
        dd = d + 17
        for nb, ok in ((c - w - 1, down and left), (c - w + 1, down and right),
                       (c + w - 1, up and left), (c + w + 1, up and right)):
            if ok and flat[nb] and dd < out[nb]:
                out[nb] = dd
                q_cell[1, t1 & mask] = nb
                q_dist[1, t1 & mask] = dd
                t1 += 1
    return n


@numba.njit(cache=True, nogil=True)
def _scale(reach, order, n, scale):  # pragma: no cover - compiled
    out = reach.ravel()
    for k in range(n):
        out[order[k]] *= scale


class Reachability:
    """Reusable buffers for repeated reachability queries on grids of one (or a growing) size."""

    def __init__(self) -> None:
        self._bits = _QUEUE_BITS
        self._alloc_queues()
        self._order = np.empty(0, dtype=np.int32)

    def _alloc_queues(self) -> None:
        self._q_cell = np.empty((2, 1 << self._bits), dtype=np.int32)
        self._q_dist = np.empty((2, 1 << self._bits), dtype=np.float32)

    def field(self, passable: np.ndarray, seeds: list[tuple[int, int, float]], resolution_m: float) -> np.ndarray:
        """float32 path distance (m) from the nearest seed (iy, ix, start distance m) over ``passable`` cells.
        Seeds outside the grid or on impassable cells are ignored."""
        h, w = passable.shape
        if self._order.shape[0] < h * w:
            self._order = np.empty(h * w, dtype=np.int32)
        unit_m = resolution_m / ORTH_UNITS
        ok = [(iy, ix, d) for iy, ix, d in seeds if 0 <= iy < h and 0 <= ix < w and passable[iy, ix]]
        seed_iy = np.array([s[0] for s in ok], dtype=np.int64)
        seed_ix = np.array([s[1] for s in ok], dtype=np.int64)
        seed_units = np.array([math.floor(s[2] / unit_m) for s in ok], dtype=np.float32)
        passable = np.ascontiguousarray(passable, dtype=np.bool_)
        while True:
            reach = np.full((h, w), np.inf, dtype=np.float32)
            n = _dijkstra(passable, seed_iy, seed_ix, seed_units, reach, self._order, self._q_cell, self._q_dist,
                          (1 << self._bits) - 1)
            if n >= 0:
                break
            self._bits += 2          # a wavefront wider than the queue: grow it and start again
            self._alloc_queues()
        _scale(reach, self._order, n, np.float32(unit_m))
        return reach


def reach_field(passable: np.ndarray, source_cell: tuple[int, int], resolution_m: float) -> np.ndarray:
    """One-off convenience: path distance (m) from ``source_cell`` (iy, ix) over ``passable``."""
    return Reachability().field(passable, [(source_cell[0], source_cell[1], 0.0)], resolution_m)
