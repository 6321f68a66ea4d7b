"""Reachability: path distance (m) from the robot over passable cells (FREE and not lethal), inf elsewhere.

The connectivity rule (the one A*, this field, the goal adapter and the explorers' view points share; A* in
``runtime/planning/kernels.py`` and ``snap_to_reach`` only read it back): passable cells are 8-connected, and a
diagonal step between two passable cells is allowed even where both cells beside it are lethal (a "squeeze").
Lethal cells are inflated obstacles, never walls: a squeeze runs between two inflation discs that touch at a cell
corner, at least ``lethal_m`` minus half a cell diagonal from any occupied cell, and is exactly what a doorway or
corridor rotated against the grid and a few centimetres wider than the robot looks like on a 5 cm grid (its
passable cells form a diagonal staircase). Refusing squeezes there made half of some houses unreachable on paper
while the footprint fits; the controller, which checks the exact rectangle, is the judge of the last centimetres.

Exact 8-connected Dijkstra in numba. With only two edge weights (orthogonal 12 units, diagonal 17 units, so
diagonal/orthogonal = 1.4167 vs sqrt(2): at most 0.2 % long) Dijkstra needs no heap: two FIFO queues, one per
weight, each stay sorted by distance because cells leave in distance order, so popping the smaller head is exact
(a two-bucket Dial's algorithm). Each cell is settled once and every operation is O(1). The search grid carries a
one-cell impassable border, so the inner loop has no bounds checks; its distance buffer is reused, and the pass
that writes the output resets it on the way.

Coarsening (``coarsen`` = 2, what the map stage uses): the search runs on 2 x 2 blocks and every passable fine cell
gets its block's distance (block-centre to block-centre, within about one block, 0.1 m, of the fine value): 4x fewer
cells (a half-explored 800 x 800 grid has ~10^5 passable cells: ~2 ms exact, ~0.5 ms coarse here). Connectivity
stays exactly the fine grid's: the passable cells of a 2 x 2 block are always 8-adjacent to each other (one
component per block), and two blocks are joined only where two of their cells are 8-adjacent across the shared
side or corner -- a side step needs a passable cell on each side of the shared edge, a corner step needs both
corner cells. Each block keeps a 4-bit mask of its passable cells and one bit per allowed step, refreshed with the
blocks a map update touched (and the ring around them), so the search loop reads one byte per settled block. So a finite reach is exactly a
cell A* can plan to, however the blocks fall (the old "block passable if any cell is" rule bridged unknown slivers
and squeezes A* refused: goals with reach 3 m that A* could not find). Larger blocks would lose that guarantee
(a 3 x 3 block's cells can form two components) and are refused.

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


# block cell-mask bits: which cells of a 2 x 2 block are passable (a coarsen=1 passable cell sets all four)
_LL, _LR, _UL, _UR = 1, 2, 4, 8          # lower-left (low iy, low ix), lower-right, upper-left, upper-right
_LEFT, _RIGHT, _LOW, _UP = _LL | _UL, _LR | _UR, _LL | _LR, _UL | _UR
# block edge bits: the steps to the eight neighbour blocks the cells allow (W = -x, S = -y)
_W, _E, _S, _N, _SW, _SE, _NW, _NE = 1, 2, 4, 8, 16, 32, 64, 128


@numba.njit(cache=True, nogil=True)
def _dijkstra(dist, edges, w, seeds, seed_units, q0, q1, mask, span):  # pragma: no cover - compiled
    """``dist``: flat int32 over a grid with a BLOCKED 1-cell border, row length ``w``, INF on passable cells on
    entry; ``edges``: per block, one bit per allowed step (``_edges``), same layout. ``q0`` / ``q1`` are the
    orthogonal / diagonal queues; an entry packs (distance << 32 | cell) in one int64, so comparing entries compares
    distances. The smallest and largest settled index go to ``span``. Returns the settled count, or -1 on queue
    overflow."""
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
        ec = edges[c]
        dn = d + 12
        e = np.int64(dn) << 32
        if (ec & _W) and dn < dist[c - 1]:
            dist[c - 1] = dn
            q0[t0 & mask] = e | (c - 1)
            t0 += 1
        if (ec & _E) and dn < dist[c + 1]:
            dist[c + 1] = dn
            q0[t0 & mask] = e | (c + 1)
            t0 += 1
        if (ec & _S) and dn < dist[c - w]:
            dist[c - w] = dn
            q0[t0 & mask] = e | (c - w)
            t0 += 1
        if (ec & _N) and dn < dist[c + w]:
            dist[c + w] = dn
            q0[t0 & mask] = e | (c + w)
            t0 += 1
        dg = d + 17
        e = np.int64(dg) << 32
        if (ec & _SW) and dg < dist[c - w - 1]:
            dist[c - w - 1] = dg
            q1[t1 & mask] = e | (c - w - 1)
            t1 += 1
        if (ec & _SE) and dg < dist[c - w + 1]:
            dist[c - w + 1] = dg
            q1[t1 & mask] = e | (c - w + 1)
            t1 += 1
        if (ec & _NW) and dg < dist[c + w - 1]:
            dist[c + w - 1] = dg
            q1[t1 & mask] = e | (c + w - 1)
            t1 += 1
        if (ec & _NE) and dg < dist[c + w + 1]:
            dist[c + w + 1] = dg
            q1[t1 & mask] = e | (c + w + 1)
            t1 += 1
    span[0] = lo
    span[1] = hi
    return n


@numba.njit(cache=True, nogil=True)
def _coarsen_into(passable, k, dist, m, edges, wp, y0, y1, x0, x1):  # pragma: no cover - compiled
    """Blocks (cy, cx) in [y0, y1) x [x0, x1) (k = 1 or 2): cell mask ``m``, and INF if any of their cells is
    passable, else BLOCKED; then the edge bits of those blocks and of the ring around them (their steps changed)."""
    h, w = passable.shape
    ch = (h + k - 1) // k
    cw = (w + k - 1) // k
    for cy in range(y0, y1):
        for cx in range(x0, x1):
            bits = 0
            if k == 1:
                if passable[cy, cx]:
                    bits = _LL | _LR | _UL | _UR
            else:
                yy = 2 * cy
                xx = 2 * cx
                if passable[yy, xx]:
                    bits |= _LL
                if xx + 1 < w and passable[yy, xx + 1]:
                    bits |= _LR
                if yy + 1 < h and passable[yy + 1, xx]:
                    bits |= _UL
                if yy + 1 < h and xx + 1 < w and passable[yy + 1, xx + 1]:
                    bits |= _UR
            i = (cy + 1) * wp + cx + 1
            m[i] = bits
            dist[i] = 2147483647 if bits else -1
    for cy in range(max(y0 - 1, 0), min(y1 + 1, ch)):
        for cx in range(max(x0 - 1, 0), min(x1 + 1, cw)):
            c = (cy + 1) * wp + cx + 1
            mc = m[c]
            e = 0
            if mc:
                if (mc & _LEFT) and (m[c - 1] & _RIGHT):
                    e |= _W
                if (mc & _RIGHT) and (m[c + 1] & _LEFT):
                    e |= _E
                if (mc & _LOW) and (m[c - wp] & _UP):
                    e |= _S
                if (mc & _UP) and (m[c + wp] & _LOW):
                    e |= _N
                # diagonals through the shared corner: both corner cells passable (squeezes included)
                if (mc & _LL) and (m[c - wp - 1] & _UR):
                    e |= _SW
                if (mc & _LR) and (m[c - wp + 1] & _UL):
                    e |= _SE
                if (mc & _UL) and (m[c + wp - 1] & _LR):
                    e |= _NW
                if (mc & _UR) and (m[c + wp + 1] & _LL):
                    e |= _NE
            edges[c] = e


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
        if coarsen not in (1, 2):
            raise ValueError("coarsen must be 1 or 2 (larger blocks would not keep the fine grid's connectivity)")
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
        self._mask = np.zeros((ch + 2) * (cw + 2), dtype=np.uint8)
        self._edges = np.zeros((ch + 2) * (cw + 2), dtype=np.uint8)
        _coarsen_into(passable, k, self._dist, self._mask, self._edges, self._wp, 0, ch, 0, cw)
        self._fine_shape = (h, w)

    def update(self, passable: np.ndarray, y0: int, y1: int, x0: int, x1: int) -> None:
        """Cells in [y0, y1) x [x0, x1) of ``passable`` changed."""
        if passable.shape != self._fine_shape:
            self.rebuild(passable)
            return
        if y1 <= y0 or x1 <= x0:
            return
        k = self.coarsen
        _coarsen_into(passable, k, self._dist, self._mask, self._edges, self._wp, y0 // k, -(-y1 // k), x0 // k,
                      -(-x1 // k))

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
            n = _dijkstra(self._dist, self._edges, wp, flat_seeds, seed_units, self._q0, self._q1,
                          (1 << self._bits) - 1, span)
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
