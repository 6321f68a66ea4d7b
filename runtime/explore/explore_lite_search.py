"""explore_lite's ``FrontierSearch::searchFrom``, ported line for line to numba (hrnr/m-explore v2.1.4).

The grid is seen as the original sees the SLAM map: costmap values FREE_SPACE 0, LETHAL 254, NO_INFORMATION 255.

1. ``nearestCell``: breadth-first over the 8-neighbourhood from the robot's cell to the first FREE cell (the
   robot's own cell if it is free); failing that the search starts at the robot's cell.
2. Breadth-first over the 4-neighbourhood (left, right, down, up): a neighbour is enqueued if its value is <= the
   current cell's and it was not visited ("descending search"), which from a free cell floods the free space;
   every other neighbour is tested as a new frontier cell.
3. A new frontier cell is UNKNOWN, not yet flagged, with a FREE cell in its 4-neighbourhood (the frontier cell is
   the unknown one). ``buildNewFrontier`` grows it breadth-first over the 8-neighbourhood of such cells.
4. Per frontier: ``size`` counts every cell; the centroid sums every cell but the initial one and divides by
   ``size`` (the original's quirk); ``min_distance`` / ``middle``: the cell (again not the initial one) closest
   in a straight line to the centre of the robot's cell.

Scratch buffers (flags and queues, one per grid size) are reused between calls; the original allocates its flag
vectors per call. The work is the original's: one flood of all reachable free space per decision.
"""
from __future__ import annotations

import math

import cv2
import numba
import numpy as np

from ..mapping.snapshot import FREE, OCCUPIED, MapSnapshot

FREE_SPACE = 0
LETHAL_OBSTACLE = 254
NO_INFORMATION = 255


def costmap_lut() -> np.ndarray:
    lut = np.full(256, NO_INFORMATION, dtype=np.uint8)
    lut[FREE] = FREE_SPACE
    lut[OCCUPIED] = LETHAL_OBSTACLE
    return lut


@numba.njit(cache=True, nogil=True)
def _is_new_frontier_cell(cm, flag, idx, w, n):  # pragma: no cover - compiled
    if cm[idx] != NO_INFORMATION or flag[idx]:
        return False
    x = idx % w
    if x > 0 and cm[idx - 1] == FREE_SPACE:
        return True
    if x < w - 1 and cm[idx + 1] == FREE_SPACE:
        return True
    if idx >= w and cm[idx - w] == FREE_SPACE:
        return True
    if idx < n - w and cm[idx + w] == FREE_SPACE:
        return True
    return False


@numba.njit(cache=True, nogil=True)
def _nhood8(idx, w, n, out):  # pragma: no cover - compiled
    """The original's nhood8 order: left, right, down, up, then the four diagonals. Returns the count."""
    x = idx % w
    k = 0
    if x > 0:
        out[k] = idx - 1
        k += 1
    if x < w - 1:
        out[k] = idx + 1
        k += 1
    if idx >= w:
        out[k] = idx - w
        k += 1
    if idx < n - w:
        out[k] = idx + w
        k += 1
    if x > 0 and idx >= w:
        out[k] = idx - 1 - w
        k += 1
    if x > 0 and idx < n - w:
        out[k] = idx - 1 + w
        k += 1
    if x < w - 1 and idx >= w:
        out[k] = idx + 1 - w
        k += 1
    if x < w - 1 and idx < n - w:
        out[k] = idx + 1 + w
        k += 1
    return k


@numba.njit(cache=True, nogil=True)
def _nearest_free(cm, pos, w, n, seen, queue):  # pragma: no cover - compiled
    nb = np.empty(8, dtype=np.int64)
    seen[:] = False
    head = 0
    tail = 1
    queue[0] = pos
    seen[pos] = True
    while head < tail:
        idx = queue[head]
        head += 1
        if cm[idx] == FREE_SPACE:
            return idx
        for j in range(_nhood8(idx, w, n, nb)):
            c = nb[j]
            if not seen[c]:
                seen[c] = True
                queue[tail] = c
                tail += 1
    return -1


@numba.njit(cache=True, nogil=True)
def _search(cm, pos, w, visited, flag, queue, fcells):  # pragma: no cover - compiled
    """Flood + frontier growth on the char map ``cm``. ``fcells`` receives every frontier's cells (frontier k in
    fcells[starts[k]:starts[k+1]], its initial cell first). Returns (starts, seed cell)."""
    n = cm.shape[0]
    seed = _nearest_free(cm, pos, w, n, visited, queue)
    if seed < 0:
        seed = pos                                  # "Could not find nearby clear cell to start search"
    visited[:] = False
    flag[:] = False
    gb = np.empty(8, dtype=np.int64)
    starts = np.empty(64, dtype=np.int64)
    nf = 0
    starts[0] = 0
    ftail = 0
    head = 0
    tail = 1
    queue[0] = seed
    visited[seed] = True
    while head < tail:
        idx = queue[head]
        head += 1
        x = idx % w
        here = cm[idx]
        for j in range(4):                          # nhood4 order: left, right, down (-w), up (+w)
            if j == 0:
                if x == 0:
                    continue
                c = idx - 1
            elif j == 1:
                if x == w - 1:
                    continue
                c = idx + 1
            elif j == 2:
                if idx < w:
                    continue
                c = idx - w
            else:
                if idx >= n - w:
                    continue
                c = idx + w
            there = cm[c]
            if there <= here and not visited[c]:    # descending search: floods FREE from a FREE seed
                visited[c] = True
                queue[tail] = c
                tail += 1
                continue
            if there != NO_INFORMATION or flag[c] or not _is_new_frontier_cell(cm, flag, c, w, n):
                continue
            flag[c] = True
            fhead = ftail                           # buildNewFrontier: BFS over nhood8 of frontier cells
            fcells[ftail] = c
            ftail += 1
            while fhead < ftail:
                f = fcells[fhead]
                fhead += 1
                for k in range(_nhood8(f, w, n, gb)):
                    g = gb[k]
                    if cm[g] == NO_INFORMATION and not flag[g] and _is_new_frontier_cell(cm, flag, g, w, n):
                        flag[g] = True
                        fcells[ftail] = g
                        ftail += 1
            nf += 1
            if nf + 1 > starts.shape[0]:
                grown = np.empty(starts.shape[0] * 2, dtype=np.int64)
                grown[:starts.shape[0]] = starts
                starts = grown
            starts[nf] = ftail
    return starts[:nf + 1], seed


@numba.njit(cache=True, nogil=True)
def _stats(fcells, starts, w, res, ox, oy, ref_x, ref_y, exclude_initial):  # pragma: no cover - compiled
    nf = starts.shape[0] - 1
    out = np.empty((nf, 8), dtype=np.float64)   # size, cx, cy, min_d, mid_x, mid_y, init_x, init_y
    for k in range(nf):
        a = starts[k]
        b = starts[k + 1]
        size = b - a
        sx = 0.0
        sy = 0.0
        best = math.inf
        mx = math.nan
        my = math.nan
        for i in range(a, b):
            c = fcells[i]
            wx = ox + (c % w + 0.5) * res
            wy = oy + (c // w + 0.5) * res
            if i == a:
                out[k, 6] = wx
                out[k, 7] = wy
                if exclude_initial:
                    continue
            sx += wx
            sy += wy
            d = math.sqrt((ref_x - wx) ** 2 + (ref_y - wy) ** 2)
            if d < best:
                best = d
                mx = wx
                my = wy
        out[k, 0] = size
        out[k, 1] = sx / size
        out[k, 2] = sy / size
        out[k, 3] = best
        out[k, 4] = mx
        out[k, 5] = my
    return out


class FrontierSearch:
    """``searchFrom`` with reusable scratch. ``search`` returns (stats (F, 8), cells (N,) flat indices, starts)
    for every frontier found (before the size filter); see ``_stats`` for the columns."""

    def __init__(self, exclude_initial: bool = True) -> None:
        self.exclude_initial = exclude_initial
        self._lut = costmap_lut()
        self._n = -1
        self._cm_of: tuple[object, np.ndarray] | None = None   # (tri it was made from, char map)

    def _scratch(self, n: int) -> None:
        if n != self._n:
            self._visited = np.zeros(n, dtype=np.bool_)
            self._flag = np.zeros(n, dtype=np.bool_)
            self._queue = np.empty(n, dtype=np.int64)
            self._fcells = np.empty(n, dtype=np.int64)
            self._n = n

    def _char_map(self, tri: np.ndarray) -> np.ndarray:
        """The costmap's char map, translated once per map (the original's costmap client does it when a map
        arrives, not per decision); snapshots are read-only, so the same array is the same map."""
        if self._cm_of is None or self._cm_of[0] is not tri:
            self._cm_of = (tri, cv2.LUT(np.ascontiguousarray(tri), self._lut).ravel())
        return self._cm_of[1]

    def search(self, snapshot: MapSnapshot) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        geo = snapshot.geometry
        iy, ix = snapshot.robot_cell
        if not geo.contains(iy, ix):      # "Robot out of costmap bounds, cannot search for frontiers"
            return np.zeros((0, 8)), np.zeros(0, np.int64), np.zeros(1, np.int64)
        cm = self._char_map(snapshot.tri)
        self._scratch(cm.shape[0])
        pos = iy * geo.width + ix
        starts, _ = _search(cm, pos, geo.width, self._visited, self._flag, self._queue, self._fcells)
        ref_x, ref_y = geo.xy_of(iy, ix)  # the original measures from the centre of the robot's cell
        stats = _stats(self._fcells, starts, geo.width, geo.resolution_m, geo.origin_x_m, geo.origin_y_m,
                       ref_x, ref_y, self.exclude_initial)
        return stats, self._fcells[:starts[-1]].copy(), starts
