"""Reachability: path distance (m) from the robot over passable cells (FREE and not lethal), inf elsewhere.

Exact 8-connected Dijkstra in numba. With only two edge weights (orthogonal 12 units, diagonal 17 units, so
diagonal/orthogonal = 1.4167 vs sqrt(2): at most 0.2 % long) Dijkstra needs no heap: two FIFO queues, one per
weight, each stay sorted by distance because cells leave in distance order, so popping the smaller head is exact
(a two-bucket Dial's algorithm). Each cell is settled once and every operation is O(1). The search grid carries a
one-cell impassable border, so the inner loop has no bounds checks; its distance buffer is reused, and the pass
that writes the output resets it on the way.

A diagonal step is allowed only when both orthogonal cells beside it are passable (no corner cutting), so a
finite reach is a path under either planner convention.

Coarsening (``coarsen`` = k > 1, the map stage uses 2): the search runs on k x k blocks, a block passable when any
of its cells is, and every passable fine cell gets its block's distance. That is 4x fewer cells for k = 2 (a
half-explored 800 x 800 grid has ~10^5 passable cells: ~2 ms exact, ~0.5 ms coarse here); distances are then
block-centre to block-centre (within about one block, 0.1 m, of the fine value). "Any" cannot leak through
obstacles, because lethal regions are at least twice the inscribed radius thick; it keeps every passage the
fine grid has. It can bridge an unknown sliver at most 2k-2 cells thick between free cells.

numba, not OpenCV: OpenCV has no geodesic distance transform over a mask, and the loop is hot and simple.
"""
from __future__ import annotations

import math

import numba
import numpy as np

ORTH_UNITS = 12
DIAG_UNITS = 17
INF_UNITS = 2**31 - 1     # passable, not reached (yet)
BLOCKED = -1              # impassable: no step ever lowers it, so the inner loop needs no separate mask
_QUEUE_BITS = 16          # 65,536 pending entries per queue; grown (and the call repeated) if a wavefront exceeds it


@numba.njit(cache=True, nogil=True)
def _dijkstra(dist, w, seeds, seed_units, q0, q1, mask, span):  # pragma: no cover - compiled
    """``dist``: flat int32 over a grid with a BLOCKED 1-cell border, row length ``w``, INF on passable cells on
    entry. ``q0`` / ``q1`` are the orthogonal / diagonal queues; an entry packs (distance << 32 | cell) in one
    int64, so comparing entries compares distances. The smallest and largest settled index go to ``span``.
    Returns the settled count, or -1 on queue overflow."""
    h0 = 0
    t0 = 0
    h1 = 0
    t1 = 0
    for k in range(seeds.shape[0]):
        c = seeds[k]
        if seed_units[k] < dist[c]:
            dist[c] = seed_units[k]
            q0[t0 & mask] = (np.int64(seed_units[k]) << 32) | c
            t0 += 1
    n = 0
    lo = span[0]
    hi = span[1]
    while True:
        if t0 - h0 > mask - 4 or t1 - h1 > mask - 4:
            return -1
        if h0 < t0:
            a = q0[h0 & mask]
            if h1 < t1 and q1[h1 & mask] < a:
                a = q1[h1 & mask]
                h1 += 1
            else:
                h0 += 1
        elif h1 < t1:
            a = q1[h1 & mask]
            h1 += 1
        else:
            break
        d = np.int32(a >> 32)
        c = a & 0xFFFFFFFF
        if d > dist[c]:
            continue                      # stale: the cell was settled closer
        n += 1
        lo = min(lo, c)
        hi = max(hi, c)
        dl = dist[c - 1]
        dr = dist[c + 1]
        dd = dist[c - w]
        du = dist[c + w]
        dn = d + 12
        e = np.int64(dn) << 32
        if dn < dl:
            dist[c - 1] = dn
            q0[t0 & mask] = e | (c - 1)
            t0 += 1
        if dn < dr:
            dist[c + 1] = dn
            q0[t0 & mask] = e | (c + 1)
            t0 += 1
        if dn < dd:
            dist[c - w] = dn
            q0[t0 & mask] = e | (c - w)
            t0 += 1
        if dn < du:
            dist[c + w] = dn
            q0[t0 & mask] = e | (c + w)
            t0 += 1
        dg = d + 17
        e = np.int64(dg) << 32
        # diagonals only between two passable orthogonal neighbours (no corner cutting)
        if dl >= 0 and dd >= 0 and dg < dist[c - w - 1]:
            dist[c - w - 1] = dg
            q1[t1 & mask] = e | (c - w - 1)
            t1 += 1
        if dr >= 0 and dd >= 0 and dg < dist[c - w + 1]:
            dist[c - w + 1] = dg
            q1[t1 & mask] = e | (c - w + 1)
            t1 += 1
        if dl >= 0 and du >= 0 and dg < dist[c + w - 1]:
            dist[c + w - 1] = dg
            q1[t1 & mask] = e | (c + w - 1)
            t1 += 1
        if dr >= 0 and du >= 0 and dg < dist[c + w + 1]:
            dist[c + w + 1] = dg
            q1[t1 & mask] = e | (c + w + 1)
            t1 += 1
    span[0] = lo
    span[1] = hi
    return n


@numba.njit(cache=True, nogil=True)
def _coarsen_into(passable, k, dist, wp, y0, y1, x0, x1):  # pragma: no cover - compiled
    """Block (cy, cx) in [y0, y1) x [x0, x1): INF if any of its k x k cells is passable, else BLOCKED."""
    h, w = passable.shape
    for cy in range(y0, y1):
        for cx in range(x0, x1):
            v = -1
            for yy in range(cy * k, min(cy * k + k, h)):
                for xx in range(cx * k, min(cx * k + k, w)):
                    if passable[yy, xx]:
                        v = 2147483647
            dist[(cy + 1) * wp + cx + 1] = v


@numba.njit(cache=True, nogil=True, fastmath=True)
def _expand(pflat, h, w, k, dist, wp, scale, oflat, y0):  # pragma: no cover - compiled
    """oflat[iy*w + ix] = block distance (m) for passable fine cells, inf otherwise, for the ``h`` rows starting at
    fine row ``y0`` (a multiple of k; the flat arrays start there too), resetting every passable block it reads
    back to INF (the rows cover every settled block, so ``dist`` is clean for the next call without a list of
    settled cells). Flat 1-D loops: numba vectorises these, not the 2-D form (3x slower measured), nor this one
    with extra loops in it (5x slower)."""
    inf = np.float32(np.inf)
    cw = (w + k - 1) // k
    cvals = np.empty(cw, np.float32)
    vals = np.empty(cw * k, np.float32)
    for iy in range(h):
        if iy % k == 0:
            row = ((iy + y0) // k + 1) * wp + 1
            for cx in range(cw):
                d = dist[row + cx]
                cvals[cx] = inf if (d == 2147483647 or d < 0) else np.float32(d) * scale
                if d >= 0:
                    dist[row + cx] = 2147483647
            for j in range(k):
                for cx in range(cw):
                    vals[cx * k + j] = cvals[cx]
        base = iy * w
        for ix in range(w):
            oflat[base + ix] = vals[ix] if pflat[base + ix] else inf


class Reachability:
    """Path-distance fields over one (growing) grid, with the block grid kept incrementally.

    ``field`` works alone (it rebuilds when the shape changes); a caller that changes ``passable`` in place tells
    it with ``update(passable, box)`` (or ``rebuild``) so only changed blocks are recomputed."""

    def __init__(self, coarsen: int = 1) -> None:
        if coarsen < 1:
            raise ValueError("coarsen must be >= 1")
        self.coarsen = coarsen
        self._bits = _QUEUE_BITS
        self._alloc_queues()
        self._fine_shape: tuple[int, int] | None = None

    def _alloc_queues(self) -> None:
        self._q0 = np.empty(1 << self._bits, dtype=np.int64)
        self._q1 = np.empty(1 << self._bits, dtype=np.int64)

    def rebuild(self, passable: np.ndarray) -> None:
        h, w = passable.shape
        k = self.coarsen
        ch, cw = -(-h // k), -(-w // k)
        self._wp = cw + 2
        self._dist = np.full((ch + 2) * (cw + 2), BLOCKED, dtype=np.int32)
        _coarsen_into(passable, k, self._dist, self._wp, 0, ch, 0, cw)
        self._fine_shape = (h, w)

    def update(self, passable: np.ndarray, y0: int, y1: int, x0: int, x1: int) -> None:
        """Cells in [y0, y1) x [x0, x1) of ``passable`` changed."""
        if passable.shape != self._fine_shape:
            self.rebuild(passable)
            return
        if y1 <= y0 or x1 <= x0:
            return
        k = self.coarsen
        _coarsen_into(passable, k, self._dist, self._wp, y0 // k, -(-y1 // k), x0 // k, -(-x1 // k))

    def field(self, passable: np.ndarray, seeds: list[tuple[int, int, float]], resolution_m: float) -> np.ndarray:
        """float32 path distance (m) from the nearest seed (iy, ix, start distance m) over ``passable``.
        Seeds outside the grid or on impassable cells are ignored."""
        passable = np.ascontiguousarray(passable, dtype=np.bool_)
        if passable.shape != self._fine_shape:
            self.rebuild(passable)
        h, w = passable.shape
        k, wp = self.coarsen, self._wp
        unit_m = resolution_m * k / ORTH_UNITS
        ok = [(iy, ix, d) for iy, ix, d in seeds if 0 <= iy < h and 0 <= ix < w and passable[iy, ix]]
        flat_seeds = np.array([(iy // k + 1) * wp + ix // k + 1 for iy, ix, _ in ok], dtype=np.int64)
        seed_units = np.array([math.floor(d / unit_m) for _, _, d in ok], dtype=np.int32)
        while True:
            span = np.array([np.iinfo(np.int64).max, -1], dtype=np.int64)
            n = _dijkstra(self._dist, wp, flat_seeds, seed_units, self._q0, self._q1, (1 << self._bits) - 1, span)
            if n >= 0:
                break
            self.rebuild(passable)    # an overflow leaves labels outside the settled span: start clean
            self._bits += 2           # with a queue big enough for this wavefront
            self._alloc_queues()
        # fine rows that can hold a settled block (padded block row r covers fine rows (r-1)*k .. r*k-1)
        y_lo, y_hi = (0, 0) if n == 0 else (min(h, (int(span[0]) // wp - 1) * k), min(h, (int(span[1]) // wp) * k))
        out = np.empty((h, w), dtype=np.float32)
        out[:y_lo] = np.inf
        out[y_hi:] = np.inf
        _expand(passable[y_lo:y_hi].view(np.uint8).ravel(), y_hi - y_lo, w, k, self._dist, wp, np.float32(unit_m),
                out[y_lo:y_hi].ravel(), y_lo)
        return out


def reach_field(passable: np.ndarray, source_cell: tuple[int, int], resolution_m: float,
                coarsen: int = 1) -> np.ndarray:
    """One-off convenience: path distance (m) from ``source_cell`` (iy, ix) over ``passable``."""
    return Reachability(coarsen).field(passable, [(source_cell[0], source_cell[1], 0.0)], resolution_m)
