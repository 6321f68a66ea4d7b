"""The log-odds ray update of one scan, in numba.

Each beam runs from its own origin cell (the sensor at the beam's firing time, so a moving robot's scan is placed
correctly) to its end cell: cells before the end get ``l_miss``; the end cell gets ``l_hit`` if the beam returned,
``l_miss`` if it is a full-mapping "no return" beam cut at the effective range. Every cell is updated at most once
per scan and a hit wins over a miss (a wall cell crossed by a neighbouring beam's free path stays a wall), as in
OctoMap's ``computeUpdate``.

A no-return beam cannot have passed through a cell the map already holds as OCCUPIED, so by default it stops
there (lowering it once; a wall that really went away erodes over a few scans and is then cleared through).
Without that, every dropout (a bin whose returns all went missing) would clear 4 m of space behind a known wall
-- the paper's literal rule, kept as ``MappingConfig.no_return_stops_at_occupied = False``.

Two passes: ``_collect`` walks every beam (integer Bresenham on flat indices) and lists each cell once, misses
then hits; ``_apply`` updates the listed cells. No per-cell call takes arrays (a helper call per cell measured
6.5x slower, stack-measurements.md §6). Along with the update, ``_apply`` keeps the tri-state view, the count of
known cells, the list of cells whose tri state changed (so inflation only redoes those) and the entropy change
summed over the cells the scan touched: unchanged (e.g. saturated) cells add exactly 0.

numba, not OpenCV line drawing: ``cv2.line`` could rasterise beams but cannot do "once per scan, hit wins" nor the
per-cell entropy bookkeeping, and 720 separate calls would cost more than the whole kernel.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from .entropy import cell_entropy_bits
from .mapio import FREE, OCCUPIED, UNKNOWN

# out_stats slots
S_DH, S_TOUCHED, S_CHANGED, S_KNOWN_DELTA, S_TRI_CHANGED = 0, 1, 2, 3, 4
# out_box slots: tri-change box [y0, y1) x [x0, x1)
B_Y0, B_Y1, B_X0, B_X1 = 0, 1, 2, 3


@numba.njit(cache=True, nogil=True)
def _state(l, l_occupied, l_free):  # pragma: no cover - compiled (scalars only: LLVM inlines it)
    if l >= l_occupied:
        return OCCUPIED
    if l <= l_free:
        return FREE
    return UNKNOWN


@numba.njit(cache=True, nogil=True)
def _collect(stf, trif, w, mark, y0s, x0s, y1s, x1s, hit, cells, stop_at_occupied):  # pragma: no cover
    """List this scan's cells once each: misses first, then hits; returns (n_miss, n_total). With
    ``stop_at_occupied`` a no-return beam ends at the first cell the map holds as OCCUPIED (lowering it once)."""
    mark_miss = 3 * mark
    mark_hit = mark_miss + 1
    n = y0s.shape[0]
    # claim the hit cells first so no free path crossing them this scan can lower them
    for k in range(n):
        if hit[k]:
            stf[y1s[k] * w + x1s[k]] = mark_hit
    m = 0
    for k in range(n):          # Bresenham from origin to end; the end cell too for no-return beams
        x = x0s[k]
        y = y0s[k]
        xe = x1s[k]
        ye = y1s[k]
        dx = abs(xe - x)
        dy = -abs(ye - y)
        sx = 1 if x < xe else -1
        sy = 1 if y < ye else -1
        err = dx + dy
        while True:
            at_end = x == xe and y == ye
            if at_end and hit[k]:
                break
            c = y * w + x
            if stf[c] < mark_miss:
                stf[c] = mark_miss
                cells[m] = c
                m += 1
            if at_end or (stop_at_occupied and not hit[k] and trif[c] == OCCUPIED):
                break
            e2 = 2 * err
            if e2 >= dy:
                err += dy
                x += sx
            if e2 <= dx:
                err += dx
                y += sy
    n_miss = m
    for k in range(n):
        if hit[k]:
            c = y1s[k] * w + x1s[k]
            if stf[c] == mark_hit:
                stf[c] = mark_hit + 1      # listed: a second beam ending here does not hit it again
                cells[m] = c
                m += 1
    return n_miss, m


@numba.njit(cache=True, nogil=True)
def _apply(lof, trif, w, cells, n_miss, n_total, params, stats, box, tri_cells, tri_old):  # pragma: no cover
    """The log-odds update of listed cells with clamping, tri/known/box bookkeeping and the entropy change.
    Cells whose tri state changed are listed in ``tri_cells`` with their previous state in ``tri_old``."""
    l_min, l_max, l_occ, l_free, l_hit, l_miss = params[0], params[1], params[2], params[3], params[4], params[5]
    changed = 0
    known_delta = 0
    n_tri = 0
    dh = 0.0
    by0, by1, bx0, bx1 = box[0], box[1], box[2], box[3]
    for i in range(n_total):
        c = cells[i]
        old = lof[c]
        new = min(max(old + (l_miss if i < n_miss else l_hit), l_min), l_max)
        if new == old:
            continue                      # saturated: contributes exactly 0 to the entropy change
        lof[c] = new
        changed += 1
        dh += cell_entropy_bits(new) - cell_entropy_bits(old)
        state = _state(new, l_occ, l_free)
        before = trif[c]
        if state != before:
            trif[c] = state
            tri_cells[n_tri] = c
            tri_old[n_tri] = before
            n_tri += 1
            if before == UNKNOWN:
                known_delta += 1
            elif state == UNKNOWN:
                known_delta -= 1
            y = c // w
            x = c - y * w
            by0 = min(by0, y)
            by1 = max(by1, y + 1)
            bx0 = min(bx0, x)
            bx1 = max(bx1, x + 1)
    stats[S_DH] += dh
    stats[S_TOUCHED] += n_total
    stats[S_CHANGED] += changed
    stats[S_KNOWN_DELTA] += known_delta
    stats[S_TRI_CHANGED] += n_tri
    box[0], box[1], box[2], box[3] = by0, by1, bx0, bx1


def integrate_beams(lo, tri, stamp, mark, y0s, x0s, y1s, x1s, hit, params, stats, box, cells, tri_cells, tri_old,
                    stop_at_occupied=True):
    """Update ``lo``/``tri`` in place for beams (y0, x0) -> (y1, x1) in cell indices (all inside the grid).

    params = (l_min, l_max, l_occupied, l_free, l_hit, l_miss) as float32; ``stamp`` marks cells touched by scan
    ``mark`` (3*mark: missed, 3*mark+1: hit claimed, 3*mark+2: hit listed; anything below 3*mark is from an
    earlier scan, so marks must increase by 1 per scan). stats/box are float64 / int64 accumulators; ``cells``,
    ``tri_cells`` (int64) and ``tri_old`` (uint8) are buffers with room for every step of every beam
    (the bound ``beam_cells`` returns). Flat indices throughout: 2-D indexing with signed indices costs wrap-around checks in the
    hottest loop."""
    w = lo.shape[1]
    n_miss, n_total = _collect(stamp.ravel(), tri.ravel(), w, mark, y0s, x0s, y1s, x1s, hit, cells,
                               stop_at_occupied)
    _apply(lo.ravel(), tri.ravel(), w, cells, n_miss, n_total, params, stats, box, tri_cells, tri_old)


@numba.njit(cache=True, nogil=True)
def beam_bounds(ox, oy, ex, ey):  # pragma: no cover - compiled
    """(x_min, y_min, x_max, y_max) over all origins and end points, in one pass."""
    x_lo = min(ox[0], ex[0])
    x_hi = max(ox[0], ex[0])
    y_lo = min(oy[0], ey[0])
    y_hi = max(oy[0], ey[0])
    for k in range(ox.shape[0]):
        x_lo = min(x_lo, ox[k], ex[k])
        x_hi = max(x_hi, ox[k], ex[k])
        y_lo = min(y_lo, oy[k], ey[k])
        y_hi = max(y_hi, oy[k], ey[k])
    return x_lo, y_lo, x_hi, y_hi


@numba.njit(cache=True, nogil=True)
def beam_cells(ox, oy, ex, ey, origin_x, origin_y, inv_res, y0s, x0s, y1s, x1s):  # pragma: no cover - compiled
    """Cell indices of origins and end points (floor); returns an upper bound on the cells the beams visit."""
    steps = 0
    for k in range(ox.shape[0]):
        x0s[k] = int(math.floor((ox[k] - origin_x) * inv_res))
        y0s[k] = int(math.floor((oy[k] - origin_y) * inv_res))
        x1s[k] = int(math.floor((ex[k] - origin_x) * inv_res))
        y1s[k] = int(math.floor((ey[k] - origin_y) * inv_res))
        steps += max(abs(y1s[k] - y0s[k]), abs(x1s[k] - x0s[k])) + 2
    return steps


@dataclass(frozen=True)
class UpdateResult:
    """What one scan's integration did."""
    delta_entropy_bits: float      # sum over touched cells of H(after) - H(before); negative = information gained
    cells_touched: int             # distinct cells updated (changed or already saturated)
    cells_changed: int             # of those, cells whose log-odds changed
    known_delta: int               # change in the number of known (FREE or OCCUPIED) cells
    tri_changed: int               # cells whose tri state changed (listed in LogOddsGrid.tri_changes)
    tri_box: tuple[int, int, int, int]   # [y0, y1) x [x0, x1) of cells whose tri state changed (empty if none)
    beams: int


def empty_box() -> np.ndarray:
    return np.array([np.iinfo(np.int64).max, -1, np.iinfo(np.int64).max, -1], dtype=np.int64)
