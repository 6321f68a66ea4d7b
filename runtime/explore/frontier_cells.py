"""Frontier cells on the inflated grid, their grouping by connectivity (the paper's Algorithm 1), and the view
points from which frontiers the robot cannot stand at are looked at.

A frontier cell is a cell the robot's centre may occupy (FREE and outside the inflation: ``cost`` <= 252, one
uint8 compare instead of the float32 ``reach_m``) with an UNKNOWN cell among its 8 neighbours: the paper's
"frontier cells on the inflated grid". Denoising is a morphological opening (OpenCV erosion then dilation) of
the base mask and of the unknown mask before the adjacency test: it drops free spurs a beam or two wide that poke
into unknown space, and unknown specks left between diverging beams, both of which would otherwise make
frontiers out of nothing. The masks are computed only inside the base cells' bounding box (padded so the
morphology sees the same neighbourhoods as on the whole grid).

That definition hides every unknown pocket behind an opening narrower than the robot's inflation (on the bundled
demo map exploration stopped at 93 % of a fully observable map). So explorers fall back, when it yields nothing
reachable, to the ``"free"`` base: every FREE cell with an unknown neighbour, except those within
``wall_gap_cells`` of an occupied cell (a gap in a wall's hits is not a way out). Such cells are linked to the
inflated grid by ``snap_to_reach``: the nearest reachable cell (finite ``reach_m``) within a radius that sees the
frontier cell (no occupied cell on the line between them), preferring cells clear of the cost ramp. (A goal on
the lethal edge is one the controller, which checks the exact footprint, often cannot settle on: in closed loop
such goals time out.) The fallback is not the first choice because along real, noisy walls it also finds many
small frontiers the robot gains nothing from, and it doubles the rescue's cost.

Grouping is Algorithm 1: take an unvisited frontier cell, flood its 8-connected component from an open list into
a closed list, repeat. ``cv2.connectedComponents(mask, connectivity=8)`` computes the same partition (the tests
assert it) and would be a fine implementation; we flood from the cell list in numba instead because it touches
only the few thousand frontier cells, not the whole 800 x 800 label image (~5 us vs ~0.6 ms on the bench scene).
"""
from __future__ import annotations

import functools
import math

import cv2
import numba
import numpy as np

from ..mapping.snapshot import FREE, OCCUPIED, UNKNOWN, MapSnapshot


MAX_PASSABLE_COST = 252      # MapSnapshot.cost: 0..252 ramp outside the inflation, 254 lethal, 255 unknown


@functools.lru_cache(maxsize=16)
def _square(size: int) -> np.ndarray:
    """A read-only square structuring element (made once per size)."""
    k = np.ones((size, size), np.uint8)
    k.setflags(write=False)
    return k


def base_mask(snapshot: MapSnapshot, base: str) -> np.ndarray:
    """uint8 255 where frontier cells may be: ``"passable"`` (FREE and outside the inflation: ``cost`` <= 252,
    one uint8 compare) or ``"free"`` (every FREE cell); inside the boundary if there is one."""
    if base == "passable":
        mask = cv2.compare(snapshot.cost, MAX_PASSABLE_COST, cv2.CMP_LE)
    elif base == "free":
        mask = cv2.compare(snapshot.tri, FREE, cv2.CMP_EQ)
    else:
        raise ValueError(f"base must be 'passable' or 'free', not {base!r}")
    if snapshot.boundary is not None:
        mask &= snapshot.boundary.view(np.uint8) * np.uint8(255)
    return mask


def frontier_mask(snapshot: MapSnapshot, denoise_cells: int = 0, base: str = "passable", wall_gap_cells: int = 0
                  ) -> np.ndarray:
    """uint8 255 at frontier cells (``base`` cells with an unknown 8-neighbour, farther than ``wall_gap_cells``
    from any occupied cell), denoised by an opening of ``denoise_cells`` (0 or 1 = raw, as Yamauchi's)."""
    out = np.zeros(snapshot.tri.shape, dtype=np.uint8)
    crop, y0, x0 = frontier_crop(snapshot, denoise_cells, base, wall_gap_cells)
    out[y0:y0 + crop.shape[0], x0:x0 + crop.shape[1]] = crop
    return out


def frontier_crop(snapshot: MapSnapshot, denoise_cells: int = 0, base: str = "passable", wall_gap_cells: int = 0
                  ) -> tuple[np.ndarray, int, int]:
    """``frontier_mask`` over the bounding box of the base cells: (mask, row offset, column offset)."""
    free = base_mask(snapshot, base)
    bx, by, bw, bh = cv2.boundingRect(free)
    if bw == 0:
        return np.zeros((0, 0), np.uint8), 0, 0
    pad = max(denoise_cells, 1) + 2 + wall_gap_cells
    h, w = free.shape
    y0, y1, x0, x1 = max(by - pad, 0), min(by + bh + pad, h), max(bx - pad, 0), min(bx + bw + pad, w)
    free = free[y0:y1, x0:x1]
    unknown = cv2.compare(snapshot.tri[y0:y1, x0:x1], UNKNOWN, cv2.CMP_EQ)
    if denoise_cells > 1:
        k = _square(denoise_cells)
        free = cv2.morphologyEx(free, cv2.MORPH_OPEN, k)
        # opening, then "has an unknown 8-neighbour" = erosion, then one dilation by (kernel + 2)
        near_unknown = cv2.dilate(cv2.erode(unknown, k), _square(denoise_cells + 2))
    else:
        near_unknown = cv2.dilate(unknown, _square(3))
    frontier = cv2.bitwise_and(free, near_unknown)
    if wall_gap_cells > 0:
        occupied = cv2.compare(snapshot.tri[y0:y1, x0:x1], OCCUPIED, cv2.CMP_EQ)
        near_wall = cv2.dilate(occupied, _square(2 * wall_gap_cells + 1))
        frontier = cv2.bitwise_and(frontier, cv2.bitwise_not(near_wall))
    return frontier, y0, x0


def anything_reachable(snapshot: MapSnapshot, radius_m: float = 0.5) -> bool:
    """Whether the map stage reached any cell near the robot (it seeds reach within 0.35 m of it)."""
    geo = snapshot.geometry
    iy, ix = snapshot.robot_cell
    r = int(math.ceil(radius_m / geo.resolution_m))
    y0, y1, x0, x1 = max(iy - r, 0), min(iy + r + 1, geo.height), max(ix - r, 0), min(ix + r + 1, geo.width)
    return y0 < y1 and x0 < x1 and bool(np.isfinite(snapshot.reach_m[y0:y1, x0:x1]).any())


@numba.njit(cache=True, nogil=True)
def _line_clear(tri, y0, x0, y1, x1):  # pragma: no cover - compiled
    """No OCCUPIED cell on the grid line between two cells (Bresenham, both ends included)."""
    dy = abs(y1 - y0)
    dx = abs(x1 - x0)
    sy = 1 if y1 > y0 else -1
    sx = 1 if x1 > x0 else -1
    err = dx - dy
    y = y0
    x = x0
    while True:
        if tri[y, x] == OCCUPIED:
            return False
        if y == y1 and x == x1:
            return True
        e2 = 2 * err
        if e2 > -dy:
            err -= dy
            x += sx
        if e2 < dx:
            err += dx
            y += sy


@numba.njit(cache=True, nogil=True)
def snap_to_reach(cells, reach, tri, cost, radius_cells, avoid, avoid_r2):  # pragma: no cover - compiled
    """For each (iy, ix): the nearest cell within ``radius_cells`` (Euclidean, in cells) with a finite ``reach``
    and a clear line of sight to it, preferring cells clear of the cost ramp (``cost`` 0: the robot can turn
    there in any orientation) over cells inside it, and none within ``avoid_r2`` (squared cells) of a point of
    ``avoid`` ((A, 2) float cell coordinates iy, ix: view points the robot stood at already, whose frontier is
    still there -- another one may see past what that one saw). Returns (cells (K, 2) int32, -1 where none; path
    distances, inf where none). Searched ring by ring, so a cell next to the reachable space costs little."""
    h, w = reach.shape
    k = cells.shape[0]
    out = np.full((k, 2), -1, dtype=np.int32)
    path = np.full(k, np.inf)
    for j in range(k):
        cy = cells[j, 0]
        cx = cells[j, 1]
        best = np.array([radius_cells * radius_cells + 1, radius_cells * radius_cells + 1])   # clear, ramp
        where = np.full((2, 2), -1, dtype=np.int64)
        for r in range(radius_cells + 1):
            if r * r > best[0]:
                break                                  # no clear cell on this ring or beyond can be nearer
            for y in range(cy - r, cy + r + 1):
                if y < 0 or y >= h:
                    continue
                step = 1 if (y == cy - r or y == cy + r) else 2 * r
                for x in range(cx - r, cx + r + 1, max(step, 1)):
                    if x < 0 or x >= w or not np.isfinite(reach[y, x]):
                        continue
                    kind = 0 if cost[y, x] == 0 else 1
                    d = (y - cy) ** 2 + (x - cx) ** 2
                    if d < best[kind] and not _near_any(avoid, avoid_r2, y, x) and _line_clear(tri, cy, cx, y, x):
                        best[kind] = d
                        where[kind, 0] = y
                        where[kind, 1] = x
        kind = 0 if where[0, 0] >= 0 else 1
        if where[kind, 0] >= 0:
            out[j, 0] = where[kind, 0]
            out[j, 1] = where[kind, 1]
            path[j] = reach[where[kind, 0], where[kind, 1]]
    return out, path


@numba.njit(cache=True, nogil=True)
def _near_any(points, r2, y, x):  # pragma: no cover - compiled
    """Whether cell (y, x) lies within sqrt(r2) cells of any of ``points`` ((A, 2) float, iy, ix)."""
    for i in range(points.shape[0]):
        if (points[i, 0] - y) ** 2 + (points[i, 1] - x) ** 2 <= r2:
            return True
    return False


def avoid_cells(geo, points_xy_m: np.ndarray, radius_m: float) -> tuple[np.ndarray, float]:
    """``snap_to_reach``'s ``avoid`` and ``avoid_r2`` for points in metres (the explorers' visited goals)."""
    pts = np.asarray(points_xy_m, dtype=np.float64).reshape(-1, 2)
    out = np.empty((pts.shape[0], 2))
    out[:, 0] = (pts[:, 1] - geo.origin_y_m) / geo.resolution_m - 0.5
    out[:, 1] = (pts[:, 0] - geo.origin_x_m) / geo.resolution_m - 0.5
    return out, float((radius_m / geo.resolution_m) ** 2)


NO_AVOID = np.zeros((0, 2))


@numba.njit(cache=True, nogil=True)
def _flood_groups(mask, seeds_xy, min_cells):  # pragma: no cover - compiled
    """Algorithm 1 over the listed cells of ``mask`` (cleared as it goes): cells in flood order (iy, ix), group
    labels 0..G-1 and sizes, keeping only groups of at least ``min_cells`` cells."""
    h, w = mask.shape
    n = seeds_xy.shape[0]
    cells = np.empty((n, 2), dtype=np.int32)
    labels = np.empty(n, dtype=np.int32)
    sizes = np.empty(n, dtype=np.int32)
    tail = 0
    group = 0
    for s in range(n):
        x0 = seeds_xy[s, 0]
        y0 = seeds_xy[s, 1]
        if mask[y0, x0] == 0:
            continue                       # already in the closed list of an earlier group
        mask[y0, x0] = 0
        start = tail
        head = tail                        # open list = cells[head:tail], closed list = cells[start:head]
        cells[tail, 0] = y0
        cells[tail, 1] = x0
        tail += 1
        while head < tail:
            y = cells[head, 0]
            x = cells[head, 1]
            head += 1
            for dy in range(-1, 2):
                for dx in range(-1, 2):
                    yy = y + dy
                    xx = x + dx
                    if 0 <= yy < h and 0 <= xx < w and mask[yy, xx] != 0:
                        mask[yy, xx] = 0
                        cells[tail, 0] = yy
                        cells[tail, 1] = xx
                        tail += 1
        if tail - start < min_cells:
            tail = start                   # too small: forget it
            continue
        labels[start:tail] = group
        sizes[group] = tail - start
        group += 1
    return cells[:tail], labels[:tail], sizes[:group]


def group_cells(mask: np.ndarray, min_cells: int = 1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(cells (N, 2) int32 (iy, ix), labels (N,) int32, sizes (G,) int32) of the 8-connected groups of ``mask``
    with at least ``min_cells`` cells (``mask`` is left untouched)."""
    found = cv2.findNonZero(mask) if mask.size else None
    if found is None:
        return np.zeros((0, 2), np.int32), np.zeros(0, np.int32), np.zeros(0, np.int32)
    return _flood_groups(mask.copy(), found.reshape(-1, 2), int(min_cells))


def frontier_groups(snapshot: MapSnapshot, denoise_cells: int, min_cells: int, base: str = "passable",
                    wall_gap_cells: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Frontier cells (grid coordinates) grouped, groups smaller than ``min_cells`` dropped."""
    crop, y0, x0 = frontier_crop(snapshot, denoise_cells, base, wall_gap_cells)
    cells, labels, sizes = group_cells(crop, min_cells)
    if cells.shape[0]:
        cells += np.array([y0, x0], dtype=np.int32)
    return cells, labels, sizes
