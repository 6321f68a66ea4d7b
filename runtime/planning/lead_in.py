"""Straight lead-ins and lead-outs at tight openings: the path meets a door along its axis, a body length early.

Why: a 0.58 m robot in a 0.66 m door has 4 cm a side, so it must enter within a few degrees of the opening's axis.
Pruning keeps the search's own cells through the opening (``prune_keep_cost``), but the shortcut that arrives
there may bend onto the axis only ~0.1 m before the jambs' faces: the robot's front is then already between the
jambs while its heading is still turning, DWA finds no legal way to finish the turn (a rotation there swings a
corner into a jamb) and the robot stalls nose-in at 10-20 degrees, backs off, and comes in the same way again.
With a lead-in the path reaches the axis ``lead_m`` before the opening, where the robot can still turn, and leaves
it as far beyond (the rear corners clear the jambs before the next turn).

The opening is where the path runs through tight cells (cost byte >= ``prune_keep_cost``: within ~0.34 m of
walls on both sides); its axis comes from the walls around the first (last) ``axis_cells`` of those cells
(``opening_axis``), not from the cells themselves: on a 5 cm grid the search's staircase through a door at 10
degrees to the grid read 16. A lead-in is added only where the path's own stretch on that axis next to the
opening is shorter than 0.9 of the lead, only where both new segments are clear in the planner's own
line-of-sight sense (``kernels.segment_clear``: no lethal or unknown cell), and never behind the vertex before it
(no backtracking).
Of the lengths from half of ``lead_m`` to 1.5 times it, a cell apart, the one whose point has the lowest cost,
then the largest clearance from lethal cells up to ``CLEARANCE_CAP_CELLS`` (where the robot may turn in place),
is taken, the nearest ``lead_m`` among equals: a side door off a 1.0 m corridor gets its lead point within a cell
or two of the corridor's centre line, where the robot can turn the 90 degrees in place, not 12 cm past it, where
it cannot (nor, from one replan to the next, on either side of it as the tight run's first cell moves). With no
clear length the path is left as it was. Where no length in that range has cost 0 (a door beside a wall that runs
on along its axis, as a jamb flush with a room's side wall: 0.35 m from it on a 0.70 m door's axis the robot can
turn in place nowhere), the lead is the longest clear one up to ``LONG_LEAD`` times ``lead_m``, no costlier: a
straight run for DWA to line up on. Each tight run's entry (``lead_ins_and_entries``: that point, or the point
``lead_m`` out on the axis where the path is on it already, and the axis) is where the controller stops and turns
before it drives in (control/entry.py) -- only where that point has cost 0: elsewhere the turn is blocked and the
stop was a stall.
"""
from __future__ import annotations

import math

import cv2
import numpy as np

from . import kernels

WALL_RADIUS_M = 0.8         # the walls within this of an opening give its axis (``opening_axis``)
LEAD_RANGE = (0.5, 1.5)     # lead lengths tried, times lead_m, a cell apart: the cheapest wins, then the one
                            # farthest from lethal cells, then the nearest lead_m
LONG_LEAD = 3.0             # where no lead point in LEAD_RANGE has cost 0 (the robot cannot turn in place there),
                            # the longest clear lead up to this, times lead_m
SQUARE_PEAK = 1.6           # walls that meet square: the best angle bunches their edges this much more than most
CLEARANCE_CAP_CELLS = 4.0   # ... farther than this (0.2 m at 5 cm: ~0.5 m from a wall, where the robot may
                            # turn in place) counts the same: a longer lead is a longer path


def door_cells(cells: np.ndarray, lethal: np.ndarray, cost: np.ndarray, keep_cost: int, door_cost: int,
               radius_cells: int = 4) -> np.ndarray:
    """bool per path cell: tight, i.e. kept by pruning and a candidate for a lead-in and an entry. A cell whose
    cost byte is ``keep_cost`` or more is; one of ``door_cost`` or more only where lethal cells lie on opposite
    sides of it (within ``radius_cells``, their directions more than 120 degrees apart): between a door's jambs
    or in a narrow corridor, not beside a single wall or round a convex corner, where keeping the search's own
    cells leaves a staircase. Such a run counts only where none of its cells is ``keep_cost`` deep (a tighter
    door keeps the extent its deep cells give, and its lead-in and entry with it). Why two levels: a 0.58 m robot
    needs an entry along the axis of a 0.70 m door too, but the ramp is that deep along every wall the path
    skirts."""
    c = cost[cells[:, 0], cells[:, 1]]
    deep = c >= keep_cost
    door = deep.copy()
    for i in np.nonzero((c >= door_cost) & ~deep)[0]:
        v = _lethal_near(lethal, cells[i], radius_cells) - cells[i]
        d = np.hypot(v[:, 0], v[:, 1])
        keep = (d > 0) & (d <= radius_cells)
        if keep.sum() < 2:
            continue
        v, d = v[keep], d[keep]
        u = v / d[:, None]
        door[i] = bool((u @ u[int(np.argmin(d))] < -0.5).any())
    out = deep.copy()
    for first, last in _tight_runs(door):          # a run with deep cells keeps its deep cells' extent
        if not deep[first:last + 1].any():
            out[first:last + 1] = True
    return out


def principal_direction(cells: np.ndarray) -> np.ndarray:
    """Unit vector (dy, dx) of the cells' principal axis, oriented from the first cell towards the last."""
    pts = cells.astype(np.float64)
    centred = pts - pts.mean(axis=0)
    _, _, vt = np.linalg.svd(centred, full_matrices=False)
    d = vt[0]
    if float(np.dot(pts[-1] - pts[0], d)) < 0:
        d = -d
    return d


def _tight_runs(tight: np.ndarray) -> list[tuple[int, int]]:
    """(first, last) index pairs of the maximal runs of True."""
    runs, i, n = [], 0, len(tight)
    while i < n:
        if tight[i]:
            j = i
            while j + 1 < n and tight[j + 1]:
                j += 1
            runs.append((i, j))
            i = j + 1
        else:
            i += 1
    return runs


def opening_axis(lethal: np.ndarray, cells: np.ndarray, radius_cells: float) -> np.ndarray:
    """The opening's axis at the path cells ``cells`` (a stretch of a tight run, first to last): the walls
    around it, i.e. the lethal cells within ``radius_cells`` of the stretch's middle, lie along one line (a door's
    wall) or along two parallel ones (a corridor); the axis is that line's direction or its normal, whichever lies
    nearer the cells' own direction, which on a 5 cm grid is good to ~15 degrees only (a staircase) where the
    walls' is good to a degree or two. The cells' own direction when the walls give no clear line."""
    rough = principal_direction(cells)
    centre = cells.mean(axis=0)
    pts = _lethal_near(lethal, centre, radius_cells)
    pts = pts[((pts - centre) ** 2).sum(axis=1) <= radius_cells ** 2]
    if len(pts) < 8:
        return rough
    centred = pts - pts.mean(axis=0)
    _, sv, vt = np.linalg.svd(centred, full_matrices=False)
    if sv[0] < 1.5 * sv[1]:
        along = _square_walls(lethal, centre, radius_cells)     # not one line: a corner's two walls?
        if along is None:
            return rough                                # clutter, not walls
    else:
        along = vt[0]
    normal = np.array([-along[1], along[0]])
    axis = along if abs(float(along @ rough)) >= abs(float(normal @ rough)) else normal
    return axis if float(axis @ rough) >= 0 else -axis


def _square_walls(lethal: np.ndarray, centre: np.ndarray, radius_cells: float) -> np.ndarray | None:
    """The walls' direction (dy, dx), modulo 90 degrees, round ``centre``: where they meet square, as a door's
    wall and the room's side wall that its jamb is flush with (an L the line fit reads as clutter, and the search's
    staircase then gave an axis 18 degrees off). The angle at which the lethal cells' edge cells, projected on it
    and on its normal, bunch most (the sum of squared counts per cell-wide bin), searched in 2 degree steps, then
    a quarter degree (the middle of the best); None where the best angle bunches them less than ``SQUARE_PEAK``
    times the median angle's (round clutter). On an L of walls at 0-88 degrees to the grid it is within 2
    degrees."""
    patch, y0, x0 = _lethal_window(lethal, centre, radius_cells)
    inner = cv2.erode(patch.astype(np.uint8), np.ones((3, 3), np.uint8), borderType=cv2.BORDER_REPLICATE)
    pts = np.argwhere(patch & ~inner.astype(bool)).astype(np.float64) + (y0, x0)
    pts = pts[((pts - centre) ** 2).sum(axis=1) <= radius_cells ** 2]
    if len(pts) < 8:
        return None
    coarse = np.radians(np.arange(0.0, 90.0, 2.0))
    scores = np.array([_bunching(pts, phi) for phi in coarse])
    if scores.max() < SQUARE_PEAK * float(np.median(scores)):
        return None
    fine = coarse[int(scores.argmax())] + np.radians(np.arange(-2.0, 2.01, 0.25))
    fine_scores = np.array([_bunching(pts, f) for f in fine])
    phi = float(fine[fine_scores >= fine_scores.max()].mean())    # the middle of a tie: bins are a cell wide
    return np.array([math.sin(phi), math.cos(phi)])


def _bunching(pts: np.ndarray, phi: float) -> float:
    """Sum of squared counts of the points (iy, ix) in cell-wide bins along direction ``phi`` and its normal."""
    c, s = math.cos(phi), math.sin(phi)
    total = 0.0
    for proj in (pts[:, 1] * c + pts[:, 0] * s, pts[:, 0] * c - pts[:, 1] * s):
        counts = np.bincount(np.rint(proj - proj.min()).astype(np.int64))
        total += float(counts @ counts)
    return total


def _lethal_near(lethal: np.ndarray, centre: np.ndarray, radius_cells: float) -> np.ndarray:
    """(n, 2) float cell coordinates of the lethal cells within a square of ``radius_cells`` around ``centre``."""
    patch, y0, x0 = _lethal_window(lethal, centre, radius_cells)
    iy, ix = np.nonzero(patch)
    return np.column_stack((iy + y0, ix + x0)).astype(np.float64)


def _lethal_window(lethal: np.ndarray, centre: np.ndarray, radius_cells: float) -> tuple[np.ndarray, int, int]:
    """The crop of ``lethal`` within a square of ``radius_cells`` around ``centre``, and its first row and column."""
    r = int(math.ceil(radius_cells))
    y0, x0 = max(int(centre[0]) - r, 0), max(int(centre[1]) - r, 0)
    return lethal[y0:int(centre[0]) + r + 1, x0:int(centre[1]) + r + 1], y0, x0


def _clearance(cells: np.ndarray, p: np.ndarray, cap_cells: float) -> float:
    """Distance (cells) from ``p`` to the nearest of ``cells``, at most ``cap_cells``."""
    if len(cells) == 0:
        return cap_cells
    return min(cap_cells, float(np.sqrt(((cells - p) ** 2).sum(axis=1).min())))


def _clear(lethal, cost, lut, a: np.ndarray, b: np.ndarray, max_mult: float) -> bool:
    ia, ib = np.rint(a).astype(np.int64), np.rint(b).astype(np.int64)
    return bool(kernels.segment_clear(lethal, cost, lut, ia[0], ia[1], ib[0], ib[1], max_mult))


def _on_axis_until(vertices: np.ndarray, end: int, step: int, axis: np.ndarray, tolerance_cells: float) -> int:
    """Walking from vertex ``end`` by ``step`` (-1 back, +1 on), the last index still on the axis line through it
    (within ``tolerance_cells``) and on the axis's side."""
    k = end
    origin = vertices[end]
    while 0 <= k + step < len(vertices):
        rel = vertices[k + step] - origin
        along = float(np.dot(rel, axis))
        if along <= 0 or abs(float(rel[0] * axis[1] - rel[1] * axis[0])) > tolerance_cells:
            break
        k += step
    return k


def _lead(vertices: np.ndarray, end: int, step: int, axis: np.ndarray, lead_cells: float, lethal, cost, lut,
          max_mult: float) -> tuple[int, int, np.ndarray] | None:
    """A replacement (lo, hi, point): the vertices strictly between the opening's ``end`` and the first vertex at
    least the lead length out along the axis (``step`` gives the side) become the lead point, when the path's own
    stretch on the axis is shorter than the lead and both new segments are clear (which length: the docstring
    above)."""
    n = len(vertices)
    k = _on_axis_until(vertices, end, step, axis, tolerance_cells=0.75)
    if not 0 <= k + step < n:
        return None                                     # the path's end itself is on the axis
    if float(np.dot(vertices[k] - vertices[end], axis)) >= 0.9 * lead_cells:
        return None                                     # already straight for long enough
    e = vertices[end]
    near_lethal = _lethal_near(lethal, e, LEAD_RANGE[1] * lead_cells + CLEARANCE_CAP_CELLS + 2)
    best = None                         # ((cost, -clearance, |length - lead|), lo, hi, p)
    for length in np.arange(LEAD_RANGE[0] * lead_cells, LEAD_RANGE[1] * lead_cells + 1e-9, 1.0):
        found = _lead_at(vertices, end, step, axis, length, lethal, cost, lut, max_mult)
        if found is not None:
            lo, hi, p, p_cost = found
            rank = (p_cost, -_clearance(near_lethal, p, CLEARANCE_CAP_CELLS), abs(length - lead_cells))
            if best is None or rank < best[0]:
                best = (rank, lo, hi, p)
    if best is not None and best[0][0] > 0:
        # no point in the usual range where the robot may turn in place: a door beside a wall that runs on along
        # its axis (a jamb flush with a room's side wall): the longest straight run, no costlier, up to
        # LONG_LEAD, for DWA to line up on before the door
        for length in np.arange(LONG_LEAD * lead_cells, LEAD_RANGE[1] * lead_cells, -1.0):
            found = _lead_at(vertices, end, step, axis, length, lethal, cost, lut, max_mult)
            if found is not None and found[3] <= best[0][0]:
                return found[:3]
    return None if best is None else best[1:]


def _cost_at(cost: np.ndarray, p: np.ndarray) -> int:
    """The cost byte of the cell nearest ``p`` (cell coordinates), 254 off the grid."""
    iy, ix = int(round(p[0])), int(round(p[1]))
    if not (0 <= iy < cost.shape[0] and 0 <= ix < cost.shape[1]):
        return 254
    return int(cost[iy, ix])


def _lead_at(vertices: np.ndarray, end: int, step: int, axis: np.ndarray, length: float, lethal, cost, lut,
             max_mult: float) -> tuple[int, int, np.ndarray, int] | None:
    """(lo, hi, point, the point's cost byte) for a lead of ``length`` cells, or None where it does not fit: off
    the grid, no vertex of the path out beyond it, or a new segment not clear."""
    h, w = lethal.shape
    n, e = len(vertices), vertices[end]
    p = e + axis * length
    if not (0 <= p[0] <= h - 1 and 0 <= p[1] <= w - 1):
        return None
    a = end + step                                  # the anchor: the first vertex out beyond the lead point
    while 0 <= a < n and float(np.dot(vertices[a] - e, axis)) < length:
        a += step
    if not 0 <= a < n:
        return None                                 # the robot (or the goal) is nearer than that: no room
    if not (_clear(lethal, cost, lut, e, p, max_mult) and _clear(lethal, cost, lut, p, vertices[a], max_mult)):
        return None
    lo, hi = (a + 1, end) if step < 0 else (end + 1, a)
    return lo, hi, p, _cost_at(cost, p)


def add_lead_ins(vertices: np.ndarray, tight: np.ndarray, lethal: np.ndarray, cost: np.ndarray, lut: np.ndarray,
                 lead_m: float, resolution_m: float, axis_cells: int = 6) -> np.ndarray:
    """The path's vertex cells (n, 2: iy, ix) as float cell coordinates, with a lead-in / lead-out point at each
    tight run (see the module's docstring). ``tight`` flags the vertices in a tight cell; ``lut`` is the
    planner's cost multipliers."""
    return lead_ins_and_entries(vertices, tight, lethal, cost, lut, lead_m, resolution_m, axis_cells)[0]


def lead_ins_and_entries(vertices: np.ndarray, tight: np.ndarray, lethal: np.ndarray, cost: np.ndarray,
                         lut: np.ndarray, lead_m: float, resolution_m: float, axis_cells: int = 6
                         ) -> tuple[np.ndarray, list[tuple[np.ndarray, np.ndarray]]]:
    """``add_lead_ins``'s vertices, and the entries: per tight run, (point, axis) in cell coordinates, the point
    ``lead_m`` out before the opening on its axis (the lead-in point where one was added) and the axis pointing
    into the opening. The controller stops there and turns onto the axis before it drives in
    (control/entry.py)."""
    out = vertices.astype(np.float64)
    runs = [r for r in _tight_runs(tight) if r[1] - r[0] >= 2]
    if lead_m <= 0 or len(vertices) < 3 or not runs:
        return out, []
    radius = WALL_RADIUS_M / resolution_m
    max_mult = float(lut[np.isfinite(lut)].max())
    lead_cells = lead_m / resolution_m
    edits: list[tuple[int, int, np.ndarray]] = []
    entries: list[tuple[np.ndarray, np.ndarray]] = []
    for first, last in runs:
        run = out[first:last + 1]
        back = -opening_axis(lethal, run[:axis_cells], radius)
        on = opening_axis(lethal, run[-axis_cells:], radius)
        lead_in = _lead(out, first, -1, back, lead_cells, lethal, cost, lut, max_mult)
        point = lead_in[2] if lead_in is not None else out[first] + back * lead_cells
        if _cost_at(cost, point) == 0:       # the robot may turn in place there (cost 0: beyond the circumscribed
            entries.append((point, -back))  # radius); elsewhere a stop to turn is a stop to stall
        for edit in (lead_in, _lead(out, last, +1, on, lead_cells, lethal, cost, lut, max_mult)):
            if edit is not None and (not edits or edit[0] >= edits[-1][1]):
                edits.append(edit)
    if not edits:
        return out, entries
    parts, i = [], 0
    for lo, hi, p in edits:
        parts.extend(out[i:lo])
        parts.append(p)
        i = hi
    parts.extend(out[i:])
    return np.asarray(parts, dtype=np.float64), entries
