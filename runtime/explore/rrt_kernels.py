"""rrt_exploration's compiled parts (hasauino/rrt_exploration): the RRT frontier detectors and the
information-gain / discount functions of ``functions.py``, ported to numba.

Grid values follow the original's OccupancyGrid reading: OCCUPIED is 100, UNKNOWN is -1, FREE is 0; a point
outside the grid reads as occupied (``gridValue`` in ``functions.py``).
"""
from __future__ import annotations

import math

import numba
import numpy as np

from ..mapping.snapshot import OCCUPIED, UNKNOWN


@numba.njit(cache=True, nogil=True)
def _value(tri, res, ox, oy, x, y):  # pragma: no cover - compiled
    """0 free, 1 occupied, -1 unknown (the original's 0 / 100 / -1)."""
    iy = int(math.floor((y - oy) / res))
    ix = int(math.floor((x - ox) / res))
    if iy < 0 or ix < 0 or iy >= tri.shape[0] or ix >= tri.shape[1]:
        return 1
    v = tri[iy, ix]
    if v == OCCUPIED:
        return 1
    if v == UNKNOWN:
        return -1
    return 0


@numba.njit(cache=True, nogil=True)
def _steer(x0, y0, x1, y1, eta):  # pragma: no cover - compiled
    d = math.sqrt((x1 - x0) ** 2 + (y1 - y0) ** 2)
    if d <= eta:
        return x1, y1
    return x0 + (x1 - x0) * eta / d, y0 + (y1 - y0) * eta / d


@numba.njit(cache=True, nogil=True)
def obstacle_free(tri, res, ox, oy, xn, yn, xw, yw, step):  # pragma: no cover - compiled
    """``ObstacleFree``: walk from (xn, yn) towards (xw, yw) in ``step`` increments. Returns (status, x, y):
    -1 stopped at the first unknown point (a frontier point), 0 an occupied point was met (this wins), 1 free."""
    n = int(math.ceil(math.sqrt((xw - xn) ** 2 + (yw - yn) ** 2)) / step)   # the original's step count
    xi, yi = xn, yn
    obs = False
    unk = False
    for _ in range(n):
        xi, yi = _steer(xi, yi, xw, yw, step)
        v = _value(tri, res, ox, oy, xi, yi)
        if v == 1:
            obs = True
        if v == -1:
            unk = True
            break
        if xi == xw and yi == yw:
            break                    # later steps would re-test the end point
    if obs:
        return 0, xi, yi
    if unk:
        return -1, xi, yi
    return 1, xi, yi


@numba.njit(cache=True, nogil=True)
def grow(tree, count, samples, eta, tri, res, ox, oy, step, reset_on_frontier, rx, ry, found):  # pragma: no cover
    """Run one detector for ``len(samples)`` iterations. ``tree`` (capacity, 2) holds ``count`` vertices; frontier
    points go to ``found``. A local detector (``reset_on_frontier``) restarts its tree at the robot (rx, ry)
    after each frontier point. Returns (count, points found, iterations done); stops early when ``tree`` or
    ``found`` is full so the caller can grow them."""
    nf = 0
    for k in range(samples.shape[0]):
        if count >= tree.shape[0] or nf >= found.shape[0]:
            return count, nf, k
        sx = samples[k, 0]
        sy = samples[k, 1]
        best = math.inf
        j = 0
        for v in range(count):                   # Nearest (the last of equals wins, as ``temp <= min``)
            d = (tree[v, 0] - sx) ** 2 + (tree[v, 1] - sy) ** 2
            if d <= best:
                best = d
                j = v
        xn, yn = _steer(tree[j, 0], tree[j, 1], sx, sy, eta)
        status, xn, yn = obstacle_free(tri, res, ox, oy, tree[j, 0], tree[j, 1], xn, yn, step)
        if status == -1:
            found[nf, 0] = xn
            found[nf, 1] = yn
            nf += 1
            if reset_on_frontier:
                tree[0, 0] = rx
                tree[0, 1] = ry
                count = 1
        elif status == 1:
            tree[count, 0] = xn
            tree[count, 1] = yn
            count += 1
    return count, nf, samples.shape[0]


@numba.njit(cache=True, nogil=True)
def information_gain(tri, res, ox, oy, px, py, r):  # pragma: no cover - compiled
    """``informationGain``: unknown cells in the (2r+1)-cell square around the point's cell whose lower-left
    corner (``point_of_index``) lies within r, times the cell area. Row ranges may run past a row's end into the
    next row, bounded as the original bounds them."""
    h, w = tri.shape
    flat = tri.ravel()
    index = int(math.floor((py - oy) / res)) * w + int(math.floor((px - ox) / res))
    rr = int(r / res)
    init = index - rr * (w + 1)
    count = 0
    for n in range(2 * rr + 1):
        start = n * w + init
        limit = (start // w + 2) * w
        for i in range(start, start + 2 * rr + 1):
            if 0 <= i < limit and i < flat.shape[0] and flat[i] == UNKNOWN:
                cx = ox + (i - (i // w) * w) * res
                cy = oy + (i // w) * res
                if math.sqrt((px - cx) ** 2 + (py - cy) ** 2) <= r:
                    count += 1
    return count * res * res


@numba.njit(cache=True, nogil=True)
def discount(tri, res, ox, oy, ax, ay, centroids, gains, r, per_cell):  # pragma: no cover - compiled
    """``discount``: every unknown cell within r of the assigned point (ax, ay) and of centroid j lowers
    gains[j] by ``per_cell`` (the original subtracts 1 per cell from a gain in m^2: its own comment says it
    should be the cell area)."""
    h, w = tri.shape
    flat = tri.ravel()
    index = int(math.floor((ay - oy) / res)) * w + int(math.floor((ax - ox) / res))
    rr = int(r / res)
    init = index - rr * (w + 1)
    for n in range(2 * rr + 1):
        start = n * w + init
        limit = (start // w + 2) * w
        for i in range(start, start + 2 * rr + 1):
            if 0 <= i < limit and i < flat.shape[0] and flat[i] == UNKNOWN:
                cx = ox + (i - (i // w) * w) * res
                cy = oy + (i // w) * res
                if math.sqrt((cx - ax) ** 2 + (cy - ay) ** 2) > r:
                    continue
                for j in range(centroids.shape[0]):
                    if math.sqrt((cx - centroids[j, 0]) ** 2 + (cy - centroids[j, 1]) ** 2) <= r:
                        gains[j] -= per_cell
    return gains
