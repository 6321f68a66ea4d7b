"""The obstacle window's compiled build (crop, points replacing the cells they explain, next-occupied table) and
its exact distance transform (cell centre to the nearest occupied centre).

Kept apart from footprint.py, which holds the tests that read the window; the build is the same bytes every time
for the same input, which a lock-step run depends on (see ``_distance_transform``).
"""
from __future__ import annotations

import math

import numba
import numpy as np

from ..mapping.snapshot import FREE, OCCUPIED, UNKNOWN

FAR_M = 1.0e6            # distance reported where the window holds no obstacle at all
UNKNOWN_COST = 255       # MapSnapshot.cost of an unknown cell (the map stage's code)


@numba.njit(cache=True, nogil=True)
def _build_window(tri, cost_src, y0, x0, unknown_is_obstacle, res32, occ, cost, nxt, dist, hxy, hmark, hrev, hlast,
                  ox, oy, res, start, uv, support_m=0.0, support_points=0, inside=None,
                  ring=None):  # pragma: no cover
    """One pass for ``ObstacleWindow.around``: the crop of ``tri`` (cells beyond the map free, or occupied with
    ``unknown_is_obstacle``) as 0/1 ``occ``, the cost crop (UNKNOWN_COST beyond the map), the points that replace
    the cells they explain (``start``/``uv``, see ``around``: per cell, the newest revolution's points and every
    point that is its position's last look, ``hlast``; with ``support_points`` > 0 only the points ``_supported``
    keeps, in the cells where it keeps any), the next-occupied-column table and the distance transform in metres
    (FAR_M everywhere when nothing is occupied). ``ring`` (R, 2): points that are obstacles but explain nothing
    (the stale points' margins, footprint.py ``_stale_rings``), added to every cell that is not a square (a
    square already covers them); ``uv`` has room for them after the returns."""
    h, w = occ.shape
    gh, gw = tri.shape
    outside = 1 if unknown_is_obstacle else 0
    for iy in range(h):
        gy = y0 + iy
        for ix in range(w):
            gx = x0 + ix
            if 0 <= gy < gh and 0 <= gx < gw:
                t = tri[gy, gx]
                occ[iy, ix] = 1 if (t == OCCUPIED or (unknown_is_obstacle and t == UNKNOWN)) else 0
                cost[iy, ix] = cost_src[gy, gx]
            else:
                occ[iy, ix] = outside
                cost[iy, ix] = UNKNOWN_COST
    n = hrev.shape[0]
    if n:
        newest = np.full(h * w, -1, np.int64)           # per cell: the newest revolution with points in it
        explained = np.zeros(h * w, np.uint8)
        cell = np.full(n, -1, np.int64)
        for k in range(n):
            ix = int(math.floor((hxy[k, 0] - ox) / res))
            iy = int(math.floor((hxy[k, 1] - oy) / res))
            if 0 <= ix < w and 0 <= iy < h:
                cell[k] = iy * w + ix
        if support_points > 0:
            _supported(tri, y0, x0, w, h, cell, hxy, hmark, hrev, hlast, support_m, support_points)
        own = cell.copy() if inside is not None else cell      # each return's own cell, before the marks below
        if inside is not None:
            for k in range(n):
                if inside[k] and cell[k] != -2:
                    cell[k] = -3                         # inside the body: explains cells, is no obstacle
        for k in range(n):
            c = cell[k]
            if c == -2:
                continue                                 # an outlier: it explains no cell
            if c == -3 and own[k] >= 0:
                explained[own[k]] = 1
            ix = int(math.floor((hmark[k, 0] - ox) / res))
            iy = int(math.floor((hmark[k, 1] - oy) / res))
            if 0 <= ix < w and 0 <= iy < h:
                explained[iy * w + ix] = 1
            if c >= 0:
                explained[c] = 1
                if hrev[k] > newest[c]:
                    newest[c] = hrev[k]
        for k in range(n):                               # counts, then offsets, then the points themselves
            c = cell[k]
            if c >= 0 and (hrev[k] == newest[c] or hlast[k]):
                start[c + 1] += 1
        ring_cell = _ring_cells(ring, occ, explained, start, ox, oy, res)
        for j in range(ring_cell.shape[0]):
            if ring_cell[j] >= 0:
                start[ring_cell[j] + 1] += 1
        for c in range(h * w):
            start[c + 1] += start[c]
        fill = start[:h * w].copy()
        for k in range(n):
            c = cell[k]
            if c >= 0 and (hrev[k] == newest[c] or hlast[k]):
                uv[fill[c], 0] = (hxy[k, 0] - ox) / res
                uv[fill[c], 1] = (hxy[k, 1] - oy) / res
                fill[c] += 1
        for j in range(ring_cell.shape[0]):
            c = ring_cell[j]
            if c >= 0:
                uv[fill[c], 0] = (ring[j, 0] - ox) / res
                uv[fill[c], 1] = (ring[j, 1] - oy) / res
                fill[c] += 1
        for c in range(h * w):
            if start[c + 1] > start[c]:
                occ[c // w, c % w] = 1
            elif explained[c]:
                occ[c // w, c % w] = 0
    any_occ = False
    for iy in range(h):
        nxt[iy, w] = w
        for ix in range(w - 1, -1, -1):
            nxt[iy, ix] = ix if occ[iy, ix] else nxt[iy, ix + 1]
            any_occ = any_occ or occ[iy, ix] == 1
    if any_occ:
        _distance_transform(occ, res32, dist)
    else:
        dist[:, :] = np.float32(FAR_M)


@numba.njit(cache=True, nogil=True)
def _ring_cells(ring, occ, explained, count, ox, oy, res):  # pragma: no cover - compiled
    """Per ring point: its window cell, or -1 beyond the window or in a square (an occupied cell no return
    explains and none lies in: ``count[c + 1]`` holds the cell's returns so far)."""
    if ring is None:
        return np.full(0, -1, np.int64)
    h, w = occ.shape
    out = np.full(ring.shape[0], -1, np.int64)
    for j in range(ring.shape[0]):
        ix = int(math.floor((ring[j, 0] - ox) / res))
        iy = int(math.floor((ring[j, 1] - oy) / res))
        if 0 <= ix < w and 0 <= iy < h:
            c = iy * w + ix
            if not (occ[iy, ix] and not explained[c] and count[c + 1] == 0):
                out[j] = c
    return out


@numba.njit(cache=True, nogil=True)
def _supported(tri, y0, x0, w, h, cell, hxy, hmark, hrev, hlast, support_m, support_points):  # pragma: no cover
    """The outlier test (hits.py, "Outliers"): a point passes with ``support_points`` points of other revolutions
    in front of it along its own beam (at most ``support_m`` off the beam's line, and not farther from the sensor
    than it), or when it is held because its position went blind (an older last look: no later revolution could
    have confirmed it; the wall corner beside the body, tests/test_collision_regressions.py). The beam is the
    point's measured-to-marked direction; where the two coincide (no hit offset) a disc of ``support_m`` is used.
    In a cell where some point passes, the others that a passing point lies behind (``_shadowed``) are dropped
    (``cell[k] = -1``: they still explain cells); in
    a cell where none passes and the grid holds it FREE, all are outliers (``cell[k] = -2``: they explain
    nothing); elsewhere (occupied, unknown, beyond the map) they all stay. Points are bucketed by window cell
    once; a point's search is its cell's 3 x 3 neighbourhood (``support_m`` is at most a cell) and stops at
    ``support_points``."""
    n = cell.shape[0]
    newest_rev = hrev.max()
    count = np.zeros(h * w + 1, np.int64)
    for k in range(n):
        if cell[k] >= 0:
            count[cell[k] + 1] += 1
    for c in range(h * w):
        count[c + 1] += count[c]
    order = np.empty(n, np.int64)
    fill = count[:h * w].copy()
    for k in range(n):
        if cell[k] >= 0:
            order[fill[cell[k]]] = k
            fill[cell[k]] += 1
    ok = np.zeros(n, np.bool_)
    cell_ok = np.zeros(h * w, np.bool_)
    for c in range(h * w):
        # Newest revolution first (the stack is oldest first): once one passes, an older point of this cell is
        # never used (the window keeps the newest revolution's points), so only its last looks are tested.
        decided = -1
        for q in range(count[c + 1] - 1, count[c] - 1, -1):
            k = order[q]
            if decided >= 0 and hrev[k] < decided and not hlast[k]:
                continue
            if (hlast[k] and hrev[k] < newest_rev) or _has_support(k, c, w, h, count, order, hxy, hmark, hrev,
                                                                    ok, support_m, support_points):
                ok[k] = True
                cell_ok[c] = True
                if decided < 0:
                    decided = hrev[k]
    gh, gw = tri.shape
    for k in range(n):
        c = cell[k]
        if c < 0 or ok[k]:
            continue
        if cell_ok[c]:
            if _shadowed(k, c, w, h, count, order, hxy, hmark, hrev, ok, support_m):
                cell[k] = -1
        else:
            gy, gx = y0 + c // w, x0 + c % w
            if 0 <= gy < gh and 0 <= gx < gw and tri[gy, gx] == FREE:
                cell[k] = -2


@numba.njit(cache=True, nogil=True)
def _shadowed(k, c, w, h, count, order, hxy, hmark, hrev, ok, support_m):  # pragma: no cover - compiled
    """Whether a passing point (of any revolution) lies behind point k along its beam, more than ``support_m``
    farther from the sensor and within ``support_m`` of the beam's line: the surface its beam really met is
    there, so k is short of it. (At twice ``support_m`` the side doors' jambs kept points 2 cm short: over the 24
    side-door scenes recoveries went 22 -> 46 and one more door was not passed; at ``support_m`` 23, as before.)
    A point with no such point behind it is the edge of what the passing points show, e.g. a convex corner's tip,
    where a beam has surface on one side only and so fewer points in front of it: dropping those retreated the
    tip 2.7 cm along its face, and DWA drove the body's corner onto it (dm_train_img_2450, ``nearest``)."""
    return _along_beam(k, c, w, h, count, order, hxy, hmark, hrev, ok, support_m, True, 1) >= 1


@numba.njit(cache=True, nogil=True)
def _has_support(k, c, w, h, count, order, hxy, hmark, hrev, ok, support_m, support_points):  # pragma: no cover
    """``_supported``'s test of point k (in window cell c): ``support_points`` points of other revolutions in front
    of it along its beam within ``support_m`` of the beam's line (a disc of ``support_m`` without a beam)."""
    return _along_beam(k, c, w, h, count, order, hxy, hmark, hrev, ok, support_m, False,
                       support_points) >= support_points


@numba.njit(cache=True, nogil=True)
def _along_beam(k, c, w, h, count, order, hxy, hmark, hrev, ok, support_m, behind, limit):  # pragma: no cover
    """Points near point k's beam (within ``support_m`` of its line, in the 3 x 3 cells round its cell c), counted
    up to ``limit``: with ``behind``, passing points (``ok``) more than ``support_m`` farther from the sensor than
    k (``limit`` where k has no beam); else points of other revolutions not farther than k (a disc of
    ``support_m`` where k has no beam). The beam is k's measured-to-marked direction."""
    ux = hmark[k, 0] - hxy[k, 0]
    uy = hmark[k, 1] - hxy[k, 1]
    norm = math.sqrt(ux * ux + uy * uy)
    tube = norm > 1e-9
    if tube:
        ux /= norm
        uy /= norm
    elif behind:
        return limit                     # no beam direction: the cell's passing points stand for it
    r2 = support_m * support_m
    found = 0
    iy, ix = c // w, c % w
    for ny in range(max(iy - 1, 0), min(iy + 2, h)):
        for nx in range(max(ix - 1, 0), min(ix + 2, w)):
            nc = ny * w + nx
            for q in range(count[nc], count[nc + 1]):
                j = order[q]
                if (not ok[j]) if behind else hrev[j] == hrev[k]:
                    continue
                dx = hxy[j, 0] - hxy[k, 0]
                dy = hxy[j, 1] - hxy[k, 1]
                along = dx * ux + dy * uy
                if not tube:
                    near = dx * dx + dy * dy <= r2
                elif behind:
                    near = along > support_m and abs(dx * uy - dy * ux) <= support_m
                else:
                    near = along <= 0.0 and abs(dx * uy - dy * ux) <= support_m
                if near:
                    found += 1
                    if found >= limit:
                        return found
    return found


@numba.njit(cache=True, nogil=True)
def _distance_transform(occ, res32, dist):  # pragma: no cover - compiled
    """Exact Euclidean distance (cell centre to nearest occupied centre) times ``res32``, in float32: the squared
    distances are integers, found exactly by Felzenszwalb & Huttenlocher's lower envelope of parabolas (columns,
    then rows; the envelope's breakpoints compared as exact fractions), and the root is rounded once to float32.
    This is what OpenCV's own DIST_MASK_PRECISE gives; its IPP path (the default in the opencv-python wheels)
    differs from it by an ulp in some cells and, worse, from one call to the next on the same input
    (opencv/opencv#24082), which a lock-step run must not depend on."""
    h, w = occ.shape
    big = (h + w) * (h + w) + 1                     # above any squared distance inside the window
    g = np.empty((h, w), np.int64)                  # squared vertical distance to the column's nearest obstacle
    last = np.full(w, -1, np.int64)
    for iy in range(h):                             # down: the nearest obstacle at or above
        for ix in range(w):
            if occ[iy, ix]:
                last[ix] = iy
            g[iy, ix] = big if last[ix] < 0 else (iy - last[ix]) * (iy - last[ix])
    last[:] = -1
    for iy in range(h - 1, -1, -1):                 # up: at or below, if nearer
        for ix in range(w):
            if occ[iy, ix]:
                last[ix] = iy
            if last[ix] >= 0:
                d = (last[ix] - iy) * (last[ix] - iy)
                if d < g[iy, ix]:
                    g[iy, ix] = d
    v = np.empty(w, np.int64)                       # the envelope's parabolas (their columns), and where each
    zn = np.empty(w, np.int64)                      # takes over: zn / zd (zd > 0), from the second one on
    zd = np.empty(w, np.int64)
    d2 = np.empty(w)                                # one row of squared distances, rooted in one tight loop
    for iy in range(h):
        k = -1
        for q in range(w):
            fq = g[iy, q]
            if fq >= big:
                continue                            # no obstacle in this column: no parabola
            sn = sd = 0
            while k >= 0:
                p = v[k]
                sn = (fq + q * q) - (g[iy, p] + p * p)       # parabola q overtakes p at sn / sd
                sd = 2 * (q - p)
                if k == 0 or sn * zd[k] > zn[k] * sd:
                    break
                k -= 1
            k += 1
            v[k] = q
            zn[k], zd[k] = sn, sd
        j = 0
        for q in range(w):
            while j < k and zn[j + 1] <= q * zd[j + 1]:      # the next parabola has taken over at q
                j += 1
            p = v[j]
            d2[q] = (q - p) * (q - p) + g[iy, p]
        for q in range(w):
            dist[iy, q] = np.float32(math.sqrt(d2[q])) * res32
