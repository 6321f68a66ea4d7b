"""numba kernels of the planner: A* with an indexed binary heap, path read-back, line-of-sight pruning.

Why numba and not numpy/scipy: A* is a sequential priority-queue loop (no vector form), and an 800x800 query
closes ~10^5 nodes; interpreted Python would take seconds. Heap helpers are ``inline='always'`` because a separate
``@njit`` call per heap operation costs several times more (stack-measurements.md §6 saw the same with the ray
update). Everything works on flat cell indices ``iy * width + ix``.

Passability: a cell is a wall when ``lethal`` is set or ``lut[cost]`` is inf; otherwise entering it costs the step
length (1 or sqrt 2) times ``lut[cost]`` (>= 1). Moves are 8-connected and a diagonal step is allowed between two
passable cells whatever the cells beside it are: the connectivity rule every reachability user shares, stated
with its reasons in ``runtime/mapping/reachability.py`` (the map stage's ``reach_m`` is finite exactly where this
search can go).
"""
from __future__ import annotations

import math

import numba
import numpy as np

SQRT2 = math.sqrt(2.0)
FOUND, EXHAUSTED, BUDGET = 0, 1, 2      # _search outcomes

_DY = np.array([0, 0, 1, -1, 1, 1, -1, -1], dtype=np.int64)
_DX = np.array([1, -1, 0, 0, 1, -1, 1, -1], dtype=np.int64)


# The open list is a binary min-heap of (hkey, hcell) pairs kept side by side, so a sift compares contiguous
# keys; pos[cell] is the cell's slot, for decrease-key.
@numba.njit(inline="always")
def _sift_up(hkey, hcell, pos, i, k, item):  # pragma: no cover - compiled
    while i > 0:
        parent = (i - 1) >> 1
        if hkey[parent] <= k:
            break
        hkey[i] = hkey[parent]
        hcell[i] = hcell[parent]
        pos[hcell[i]] = i
        i = parent
    hkey[i] = k
    hcell[i] = item
    pos[item] = i


@numba.njit(inline="always")
def _sift_down(hkey, hcell, pos, size, i, k, item):  # pragma: no cover - compiled
    while True:
        child = 2 * i + 1
        if child >= size:
            break
        right = child + 1
        if right < size and hkey[right] < hkey[child]:
            child = right
        if hkey[child] >= k:
            break
        hkey[i] = hkey[child]
        hcell[i] = hcell[child]
        pos[hcell[i]] = i
        i = child
    hkey[i] = k
    hcell[i] = item
    pos[item] = i


@numba.njit(cache=True, nogil=True)
def step_multipliers(lethal, cost, lut, out):  # pragma: no cover - compiled
    """Fill ``out``, a flat (h+2)*(w+2) multiplier grid, with an inf border so the search needs no bounds
    checks."""
    h, w = lethal.shape
    wp = w + 2
    out[:] = math.inf
    for iy in range(h):
        row = (iy + 1) * wp + 1
        for ix in range(w):
            if not lethal[iy, ix]:
                out[row + ix] = lut[cost[iy, ix]]


@numba.njit(cache=True, nogil=True)
def search(mult, wp, goal, h_weight, g, parent, state, hkey, hcell, pos, size_box,
           budget):  # pragma: no cover - compiled
    """Run A* for at most ``budget`` expansions from the open list in ``hkey/hcell[:size_box[0]]``.

    Cells are indices into the padded grid ``mult`` (row width ``wp``). ``state``: 0 new, 1 open, 2 closed.
    Resumable: call again with the same arrays after BUDGET. Returns (outcome, expansions done in this call).
    """
    offsets = (1, -1, wp, -wp, wp + 1, wp - 1, -wp + 1, -wp - 1)
    gy = goal // wp
    gx = goal - gy * wp
    size = size_box[0]
    done = 0
    while size > 0:
        if done >= budget:
            size_box[0] = size
            return BUDGET, done
        cur = hcell[0]
        size -= 1
        if size > 0:
            _sift_down(hkey, hcell, pos, size, 0, hkey[size], hcell[size])
        state[cur] = 2
        done += 1
        if cur == goal:
            size_box[0] = size
            return FOUND, done
        g_cur = g[cur]
        for k in range(8):
            n = cur + offsets[k]
            m = mult[n]
            if m == math.inf or state[n] == 2:
                continue
            step = SQRT2 * m if k >= 4 else m
            new_g = g_cur + step
            if state[n] == 1 and new_g >= g[n]:
                continue
            g[n] = new_g
            parent[n] = cur
            ny = n // wp
            ddx = abs(n - ny * wp - gx)
            ddy = abs(ny - gy)
            lo = min(ddx, ddy)
            f = new_g + h_weight * ((max(ddx, ddy) - lo) + SQRT2 * lo)
            if state[n] == 0:
                state[n] = 1
                size += 1
                _sift_up(hkey, hcell, pos, size - 1, f, n)
            else:
                _sift_up(hkey, hcell, pos, pos[n], f, n)
    size_box[0] = 0
    return EXHAUSTED, done


@numba.njit(cache=True, nogil=True)
def read_path(parent, start, goal, wp):  # pragma: no cover - compiled
    """(N, 2) int64 cells (iy, ix) of the unpadded grid from start to goal, following ``parent`` back from the
    goal (``start``/``goal``/``parent`` are padded indices, row width ``wp``)."""
    n = 1
    c = goal
    while c != start:
        c = parent[c]
        n += 1
    out = np.empty((n, 2), dtype=np.int64)
    c = goal
    for i in range(n - 1, -1, -1):
        out[i, 0] = c // wp - 1
        out[i, 1] = c - (c // wp) * wp - 1
        if i > 0:
            c = parent[c]
    return out


@numba.njit(inline="always")
def _cell_ok(lethal, cost, lut, iy, ix, max_mult):  # pragma: no cover - compiled
    return (not lethal[iy, ix]) and lut[cost[iy, ix]] <= max_mult


@numba.njit(cache=True, nogil=True)
def segment_clear(lethal, cost, lut, y0, x0, y1, x1, max_mult):  # pragma: no cover - compiled
    """True if every cell the centre-to-centre segment touches is passable with multiplier <= ``max_mult``.

    Supercover walk in exact integer arithmetic: where the segment passes through a cell corner, both side
    cells are checked. Stricter than the search, which may squeeze diagonally between two lethal cells: a shortcut
    never adds a squeeze the search did not take (pruning then keeps the cells on either side of it).
    """
    adx = abs(x1 - x0)
    ady = abs(y1 - y0)
    sx = 1 if x1 > x0 else -1
    sy = 1 if y1 > y0 else -1
    x, y, nx, ny = x0, y0, 0, 0
    if not _cell_ok(lethal, cost, lut, y, x, max_mult):
        return False
    while nx < adx or ny < ady:
        a = (2 * nx + 1) * ady        # next x-crossing is at t = (2nx+1) / (2 adx), y-crossing likewise
        b = (2 * ny + 1) * adx
        if nx < adx and ny < ady and a == b:
            if not (_cell_ok(lethal, cost, lut, y, x + sx, max_mult)
                    and _cell_ok(lethal, cost, lut, y + sy, x, max_mult)):
                return False
            x += sx
            y += sy
            nx += 1
            ny += 1
        elif ny >= ady or (nx < adx and a < b):
            x += sx
            nx += 1
        else:
            y += sy
            ny += 1
        if not _cell_ok(lethal, cost, lut, y, x, max_mult):
            return False
    return True


@numba.njit(cache=True, nogil=True)
def prune_kept(cells, lethal, cost, lut, keep):  # pragma: no cover - compiled
    """Indices of the cells kept by greedy line-of-sight shortcutting.

    From each kept cell, the path jumps to the farthest later cell it can see, where "see" also requires that no
    cell on the shortcut costs more than the worst cell of the stretch it replaces: shortcuts may not cut
    through the inflation ramp the search chose to skirt. A cell flagged in ``keep`` (bool per cell: deep in the
    ramp, a door, a narrow passage) is never skipped, so the path through a tight opening stays the
    search's own, down the ramp's valley along the opening's axis, instead of a chord that enters it at an angle
    the body cannot turn out of (a 0.58 m robot in a 0.68 m door must be within ~5 degrees of its axis).
    """
    n = cells.shape[0]
    out = np.empty(n, dtype=np.int64)
    out[0] = 0
    m = 1
    anchor = 0
    while anchor < n - 1:
        best = anchor + 1
        worst = max(lut[cost[cells[anchor, 0], cells[anchor, 1]]], lut[cost[cells[best, 0], cells[best, 1]]])
        j = anchor + 2
        tight = keep[anchor] or keep[best]
        while j < n and not tight:
            tight = keep[j]
            worst = max(worst, lut[cost[cells[j, 0], cells[j, 1]]])
            if not segment_clear(lethal, cost, lut, cells[anchor, 0], cells[anchor, 1], cells[j, 0],
                                 cells[j, 1], worst):
                break
            best = j
            j += 1
        out[m] = best
        m += 1
        anchor = best
    return out[:m]


@numba.njit(cache=True, nogil=True)
def prune(cells, lethal, cost, lut, keep_cost=256):  # pragma: no cover - compiled
    """``prune_kept`` keeping every cell whose cost byte is ``keep_cost`` or more."""
    keep = np.empty(cells.shape[0], dtype=np.bool_)
    for i in range(cells.shape[0]):
        keep[i] = cost[cells[i, 0], cells[i, 1]] >= keep_cost
    return prune_kept(cells, lethal, cost, lut, keep)
