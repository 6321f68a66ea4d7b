"""Frontier cells on the inflated grid and their grouping by connectivity (the paper's Algorithm 1).

A frontier cell here is a cell the robot can stand on and reach (finite ``reach_m``: FREE, outside the inflation,
connected to the robot) with an UNKNOWN cell among its 8 neighbours. Denoising is a morphological opening
(OpenCV erosion then dilation) of the passable mask and of the unknown mask before the adjacency test: it drops
free spurs a beam or two wide that poke into unknown space, and unknown specks left between diverging beams, both
of which would otherwise make frontiers out of nothing.

The masks are built from the passable cells (``cost`` <= 252: FREE and outside the inflation, one uint8 compare)
rather than from ``reach_m`` (a float32 grid four times the bytes), inside the passable cells' bounding box;
reachability is then checked once per group. That is exact: a cell of the opened mask lies in a 3 x 3 block of
passable cells, all connected to it, so the opening of the reachable cells is the opening of the passable ones
restricted to the reachable component, and a frontier group lies in one component.

Grouping is Algorithm 1: take an unvisited frontier cell, flood its 8-connected component from an open list into
a closed list, repeat. ``cv2.connectedComponents(mask, connectivity=8)`` computes the same partition (the tests
assert it) and would be a fine implementation; we flood from the cell list in numba instead because it touches
only the few thousand frontier cells, not the whole 800 x 800 label image (~5 us vs ~0.6 ms on the bench scene).
"""
from __future__ import annotations

import math

import cv2
import numba
import numpy as np

from ..mapping.snapshot import UNKNOWN, MapSnapshot

MAX_PASSABLE_COST = 252      # MapSnapshot.cost: 0..252 ramp outside the inflation, 254 lethal, 255 unknown


def passable_mask(snapshot: MapSnapshot) -> np.ndarray:
    """uint8 255 where the robot's centre may be (FREE, not lethal), inside the boundary if there is one."""
    mask = cv2.compare(snapshot.cost, MAX_PASSABLE_COST, cv2.CMP_LE)
    if snapshot.boundary is not None:
        mask &= snapshot.boundary.view(np.uint8) * np.uint8(255)
    return mask


def frontier_mask(snapshot: MapSnapshot, denoise_cells: int = 0) -> np.ndarray:
    """uint8 255 at frontier cells: reachable, with an unknown 8-neighbour; denoised by an opening of
    ``denoise_cells`` (0 or 1 = raw, as Yamauchi's)."""
    out = np.zeros(snapshot.tri.shape, dtype=np.uint8)
    crop, y0, x0 = frontier_crop(snapshot, denoise_cells)
    out[y0:y0 + crop.shape[0], x0:x0 + crop.shape[1]] = crop
    out[~np.isfinite(snapshot.reach_m)] = 0
    return out


def frontier_crop(snapshot: MapSnapshot, denoise_cells: int = 0) -> tuple[np.ndarray, int, int]:
    """The frontier mask of the passable cells (reachable or not), computed only over their bounding box
    (padded so the morphology sees the same neighbourhoods as on the whole grid): (mask, row and column
    offsets)."""
    passable = passable_mask(snapshot)
    bx, by, bw, bh = cv2.boundingRect(passable)
    if bw == 0:
        return np.zeros((0, 0), np.uint8), 0, 0
    pad = max(denoise_cells, 1) + 2
    h, w = passable.shape
    y0, y1, x0, x1 = max(by - pad, 0), min(by + bh + pad, h), max(bx - pad, 0), min(bx + bw + pad, w)
    passable = passable[y0:y1, x0:x1]
    unknown = cv2.compare(snapshot.tri[y0:y1, x0:x1], UNKNOWN, cv2.CMP_EQ)
    if denoise_cells > 1:
        k = np.ones((denoise_cells, denoise_cells), np.uint8)
        passable = cv2.morphologyEx(passable, cv2.MORPH_OPEN, k)
        # opening, then "has an unknown 8-neighbour" = erosion, then one dilation by (kernel + 2)
        near_unknown = cv2.dilate(cv2.erode(unknown, k), np.ones((denoise_cells + 2,) * 2, np.uint8))
    else:
        near_unknown = cv2.dilate(unknown, np.ones((3, 3), np.uint8))
    return cv2.bitwise_and(passable, near_unknown), y0, x0


def anything_reachable(snapshot: MapSnapshot, radius_m: float = 0.5) -> bool:
    """Whether the map stage reached any cell near the robot (it seeds reach within 0.35 m of it)."""
    geo = snapshot.geometry
    iy, ix = snapshot.robot_cell
    r = int(math.ceil(radius_m / geo.resolution_m))
    y0, y1, x0, x1 = max(iy - r, 0), min(iy + r + 1, geo.height), max(ix - r, 0), min(ix + r + 1, geo.width)
    return y0 < y1 and x0 < x1 and bool(np.isfinite(snapshot.reach_m[y0:y1, x0:x1]).any())


@numba.njit(cache=True, nogil=True)
def _flood_groups(mask, seeds_xy, min_cells, reach, y_off, x_off):  # pragma: no cover - compiled
    """Algorithm 1 over the listed cells of ``mask`` (cleared as it goes): cells in flood order (iy, ix, in
    ``mask``'s coordinates), group labels 0..G-1 and sizes, keeping groups of at least ``min_cells`` cells whose
    first cell has a finite ``reach`` (``reach`` is the whole grid; the mask sits at (y_off, x_off) in it)."""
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
        if tail - start < min_cells or not np.isfinite(reach[y0 + y_off, x0 + x_off]):
            tail = start                   # too small, or not connected to the robot: forget it
            continue
        labels[start:tail] = group
        sizes[group] = tail - start
        group += 1
    return cells[:tail], labels[:tail], sizes[:group]


def group_cells(mask: np.ndarray, min_cells: int = 1, reach: np.ndarray | None = None, y_off: int = 0,
                x_off: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(cells (N, 2) int32 (iy, ix), labels (N,) int32, sizes (G,) int32) of the 8-connected groups of ``mask``
    with at least ``min_cells`` cells (and, given ``reach``, a finite reach); ``mask`` is left untouched."""
    found = cv2.findNonZero(mask) if mask.size else None
    if found is None:
        return np.zeros((0, 2), np.int32), np.zeros(0, np.int32), np.zeros(0, np.int32)
    if reach is None:
        reach = np.zeros((mask.shape[0] + y_off, mask.shape[1] + x_off), np.float32)
    return _flood_groups(mask.copy(), found.reshape(-1, 2), int(min_cells), reach, int(y_off), int(x_off))


def frontier_groups(snapshot: MapSnapshot, denoise_cells: int, min_cells: int
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
    """Frontier cells (grid coordinates) grouped, groups smaller than ``min_cells`` or out of reach dropped; the
    last item says whether anything is reachable at all (if not, the robot is boxed in or has no map yet)."""
    crop, y0, x0 = frontier_crop(snapshot, denoise_cells)
    cells, labels, sizes = group_cells(crop, min_cells, snapshot.reach_m, y0, x0)
    if cells.shape[0]:
        cells += np.array([y0, x0], dtype=np.int32)
        return cells, labels, sizes, True
    return cells, labels, sizes, anything_reachable(snapshot)
