"""The paper's frontier rescue as one pure function of a snapshot: denoise, frontier cells on the inflated grid,
connectivity groups (Algorithm 1), Mean-Shift clusters, greedy choice by path cost.

Mean-Shift runs on the frontier cells downsampled per group: cells of one group that share a ``block_m`` block
become one point at their mean, weighted by their count (blocks never mix groups). Seeds are scikit-learn's bin
seeds of the full cell set (bin size = bandwidth), so seeding is exactly what ``MeanShift(bin_seeding=True)``
would do on all cells; the weighted kernel then sees ~``block``-times fewer points. Converged modes are merged
within ``merge_m`` (half a bandwidth), not a whole bandwidth as scikit-learn does: along a straight frontier a
flat kernel's modes are not unique, so which of two modes ~1 m apart survives a bandwidth-wide merge flips with
the smallest change of the point set (the downsampling is one), and a bandwidth-wide merge then misses a centre
plain Mean-Shift keeps by up to a bandwidth. Merging at half a bandwidth costs a few more candidates. The tests
check, on three committed scenes, that every centre plain scikit-learn Mean-Shift finds on all cells has one of
ours within half a bandwidth.

Each centre becomes a candidate goal: the frontier cell nearest to it (the representative cell of the nearest
block), or, if the robot cannot turn there (inside the cost ramp) or cannot stand there (the fallback base),
the nearest reachable cell that sees it, preferring cells clear of the ramp, within ``view_radius_m``
(``frontier_cells.snap_to_reach``; 2 m: half the effective range, so the unknown beyond is in range from
there). A candidate is reachable and outside the inflation by construction (the shared goal adapter then keeps
it as it is); a cluster with no such cell is kept, marked unreachable (infinite cost). The cost is the path
distance there (``reach_m``, from the map stage: one lookup) minus ``gain_weight`` times the frontier length of
its cluster (the cells whose nearest centre it is). The caller picks the cheapest candidate it may use.

Work per call: a few whole-crop OpenCV passes (compare, opening, erosion, dilation, and) over the bounding box
of the passable cells, then only frontier-sized work in one compiled call.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numba
import numpy as np

from ..mapping.snapshot import MapSnapshot
from .config import FrontierConfig
from .frontier_cells import NO_AVOID, _flood_groups, anything_reachable, avoid_cells, frontier_crop, snap_to_reach
from .meanshift import mean_shift_core, nearest_centre


@dataclass(frozen=True)
class RescueResult:
    cells: np.ndarray          # (N, 2) int32 (iy, ix) frontier cells that were clustered
    labels: np.ndarray         # (N,) group of each cell
    n_groups: int
    points_xy_m: np.ndarray    # (P, 2) downsampled points fed to Mean-Shift
    weights: np.ndarray        # (P,) cells per point
    centres_xy_m: np.ndarray   # (K, 2) Mean-Shift centres, strongest first
    goal_cells: np.ndarray     # (K, 2) int (iy, ix) candidate goal per centre (-1 where none is reachable)
    goals_xy_m: np.ndarray     # (K, 2) their cell centres (NaN where none)
    path_m: np.ndarray         # (K,) path distance to each candidate (inf where none)
    size_m: np.ndarray         # (K,) frontier length of each cluster
    cost: np.ndarray           # (K,) path_m - gain_weight * size_m
    order: np.ndarray          # (K,) candidate indices, cheapest first
    any_reachable: bool = True  # False: nothing is reachable (robot boxed in, or no map yet)
    base: str = "passable"      # which frontier definition produced it

    @property
    def reachable(self) -> np.ndarray:
        return np.isfinite(self.path_m)

    @property
    def empty(self) -> bool:
        return self.centres_xy_m.shape[0] == 0


@numba.njit(cache=True, nogil=True)
def _downsample(cells, labels, block, res, ox, oy):  # pragma: no cover - compiled
    """Per (group, block): mean position (m), count and the cell nearest that mean. Cells arrive group by group
    (flood order), so a dense block map, cleared after each group, finds a cell's point in O(1)."""
    n = cells.shape[0]
    pts = np.zeros((n, 2), dtype=np.float64)
    wts = np.zeros(n, dtype=np.float64)
    rep = np.full(n, -1, dtype=np.int64)
    if n == 0:
        return pts, wts, rep
    by0 = cells[:, 0].min() // block
    bx0 = cells[:, 1].min() // block
    nbx = cells[:, 1].max() // block - bx0 + 1
    slot = np.full((cells[:, 0].max() // block - by0 + 1) * nbx, -1, dtype=np.int64)
    point_of = np.empty(n, dtype=np.int64)
    m = 0
    first = 0
    for i in range(n + 1):
        if i == n or (i > first and labels[i] != labels[first]):
            for k in range(first, i):          # group done: means, then representatives, then clear its slots
                b = (cells[k, 0] // block - by0) * nbx + cells[k, 1] // block - bx0
                slot[b] = -1
            first = i
            if i == n:
                break
        b = (cells[i, 0] // block - by0) * nbx + cells[i, 1] // block - bx0
        if slot[b] < 0:
            slot[b] = m
            m += 1
        p = slot[b]
        point_of[i] = p
        pts[p, 0] += ox + (cells[i, 1] + 0.5) * res
        pts[p, 1] += oy + (cells[i, 0] + 0.5) * res
        wts[p] += 1.0
    for p in range(m):
        pts[p, 0] /= wts[p]
        pts[p, 1] /= wts[p]
    best = np.full(m, np.inf)
    for i in range(n):
        p = point_of[i]
        d = (ox + (cells[i, 1] + 0.5) * res - pts[p, 0]) ** 2 + (oy + (cells[i, 0] + 0.5) * res - pts[p, 1]) ** 2
        if d < best[p]:
            best[p] = d
            rep[p] = i
    return pts[:m], wts[:m], rep[:m]


@numba.njit(cache=True, nogil=True)
def _cell_bin_seeds(cells, res, ox, oy, bin_size):  # pragma: no cover - compiled
    """``sklearn.cluster.get_bin_seeds`` of the cell centres (min_bin_freq 1): every occupied bin's rounded
    coordinates (half to even, as numpy) times the bin size, in float32 as scikit-learn computes them."""
    n = cells.shape[0]
    bx = np.empty(n, dtype=np.int64)
    by = np.empty(n, dtype=np.int64)
    for i in range(n):
        bx[i] = int(np.rint((ox + (cells[i, 1] + 0.5) * res) / bin_size))
        by[i] = int(np.rint((oy + (cells[i, 0] + 0.5) * res) / bin_size))
    x0 = bx.min()
    y0 = by.min()
    ny = by.max() - y0 + 1
    seen = np.zeros((bx.max() - x0 + 1) * ny, dtype=np.bool_)
    seeds = np.empty((n, 2), dtype=np.float64)
    m = 0
    for i in range(n):
        b = (bx[i] - x0) * ny + (by[i] - y0)
        if not seen[b]:
            seen[b] = True
            seeds[m, 0] = np.float32(bx[i]) * np.float32(bin_size)
            seeds[m, 1] = np.float32(by[i]) * np.float32(bin_size)
            m += 1
    if m == n:                         # every point its own bin: scikit-learn seeds from the points
        for i in range(n):
            seeds[i, 0] = ox + (cells[i, 1] + 0.5) * res
            seeds[i, 1] = oy + (cells[i, 0] + 0.5) * res
    return seeds[:m]


@numba.njit(cache=True, nogil=True)
def _clusters(crop, found, y0, x0, min_cells, block, res, ox, oy, bandwidth, max_iter, merge, reach, tri, cost,
              gain_weight, view_cells, avoid, avoid_r2):  # pragma: no cover - compiled
    """Everything after the mask, in one compiled call: groups, per-group downsampling, bin seeds, Mean-Shift,
    cluster sizes, candidate cells (snapped onto the reachable grid), path distances and costs."""
    cells, labels, sizes = _flood_groups(crop, found, min_cells)
    for i in range(cells.shape[0]):
        cells[i, 0] += y0
        cells[i, 1] += x0
    pts, wts, rep = _downsample(cells, labels, block, res, ox, oy)
    k = 0
    if cells.shape[0] > 0:
        seeds = _cell_bin_seeds(cells, res, ox, oy, bandwidth)
        centres, _ = mean_shift_core(pts, wts, seeds, bandwidth, max_iter, merge)
        k = centres.shape[0]
    else:
        centres = np.zeros((0, 2))
    size_m = np.zeros(k)
    for p, c in enumerate(nearest_centre(pts, centres)):       # cluster of each point
        size_m[c] += wts[p] * res
    closest = nearest_centre(centres, pts)                      # the point nearest each centre
    near = np.empty((k, 2), dtype=np.int32)
    for j in range(k):                                          # ... and its cell nearest the block's mean
        near[j, 0] = cells[rep[closest[j]], 0]
        near[j, 1] = cells[rep[closest[j]], 1]
    goal_cells, path = snap_to_reach(near, reach, tri, cost, view_cells, avoid, avoid_r2)
    goals = np.full((k, 2), np.nan)
    for j in range(k):
        if goal_cells[j, 0] >= 0:
            goals[j, 0] = ox + (goal_cells[j, 1] + 0.5) * res
            goals[j, 1] = oy + (goal_cells[j, 0] + 0.5) * res
    return cells, labels, sizes, pts, wts, centres, goal_cells, goals, path, size_m, path - gain_weight * size_m


def rescue(snapshot: MapSnapshot, config: FrontierConfig | None = None, base: str = "passable",
           visited_xy_m: np.ndarray | None = None) -> RescueResult:
    """Candidates for the next goal, cheapest first; unreachable ones (no reachable cell that sees their
    frontier within ``view_radius_m``) last with an infinite cost. ``base``: frontier cells on the inflated grid
    (``"passable"``) or, as the fallback, on every free cell (``"free"``; see frontier_cells.py).
    ``visited_xy_m``: goals reached already; no view point is placed within ``visited_radius_m`` of one (a
    frontier still there was not seen from it, and may be from another place). Blacklists and hysteresis are the
    explorer's business."""
    cfg = config or FrontierConfig()
    geo = snapshot.geometry
    res = geo.resolution_m
    min_cells = max(1, int(math.ceil(cfg.min_group_m / res - 1e-9)))
    wall_gap = cfg.wall_gap_cells if base == "free" else 0     # outside the inflation no wall is that near
    crop, y0, x0 = frontier_crop(snapshot, cfg.denoise_cells, base, wall_gap)
    found = cv2.findNonZero(crop) if crop.size else None
    if found is None:
        z = np.zeros((0, 2), np.int32)
        return _empty(z, np.zeros(0, np.int32), 0, anything_reachable(snapshot), base)
    block = max(1, int(round(cfg.block_m / res)))
    (cells, labels, sizes, pts, wts, centres, goal_cells, goals, path, size_m, cost) = _clusters(
        crop, found.reshape(-1, 2), y0, x0, min_cells, block, res, geo.origin_x_m, geo.origin_y_m,
        float(cfg.bandwidth_m), int(cfg.max_iter), float(cfg.merge_m), snapshot.reach_m, snapshot.tri,
        snapshot.cost, float(cfg.gain_weight), int(math.floor(cfg.view_radius_m / res + 1e-9)),
        *_avoid(geo, visited_xy_m, cfg.visited_radius_m))
    any_reachable = bool(np.isfinite(path).any()) or anything_reachable(snapshot)
    return RescueResult(cells, labels, int(sizes.shape[0]), pts, wts, centres, goal_cells, goals, path, size_m,
                        cost, np.argsort(cost, kind="stable"), any_reachable, base)


def _avoid(geo, visited_xy_m: np.ndarray | None, radius_m: float) -> tuple[np.ndarray, float]:
    if visited_xy_m is None or len(visited_xy_m) == 0:
        return NO_AVOID, 0.0
    return avoid_cells(geo, visited_xy_m, radius_m)


def _empty(cells: np.ndarray, labels: np.ndarray, n_groups: int, any_reachable: bool, base: str) -> RescueResult:
    z2, z1 = np.zeros((0, 2)), np.zeros(0)
    return RescueResult(cells, labels, n_groups, z2, z1, z2, np.zeros((0, 2), np.int32), z2, z1, z1, z1,
                        np.zeros(0, np.int64), any_reachable, base)
