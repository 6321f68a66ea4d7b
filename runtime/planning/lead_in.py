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
clear length the path is left as it was. Where no point of the axis in that range has cost 0 (a door beside a
wall that runs on along its axis, as a jamb flush with a room's side wall: 0.35 m from it on a 0.70 m door's axis
the robot can turn in place nowhere), the lead is the longest clear one up to ``LONG_LEAD`` times ``lead_m``, no
costlier: a straight run for DWA to line up on.

Two options (``PlannerConfig.turn_leads``, on; ``centre_runs``, off). With ``turn_leads`` the
lead-in there is a turn instead: a point beside the axis where the robot can turn (cost 0, a cell beyond the
first such), from which the path meets the axis at 10-20 degrees at least ``lead_m`` before the door
(``_turn_lead``; the path backs off to it when the robot is nearer the door, and a later plan keeps it,
``_kept_turn``). A robot that arrived square at the axis there had to turn nose to the wall, and one that DWA
brought in diagonally could not straighten between the jambs. With ``centre_runs`` a straight tight run is moved
onto the opening's centre line first (``_centre_run``: the middle between the lethal cells either side): the
search's cells wander across a door's few free cells, 4.5 cm off a corner door's middle, and the leads placed from
them inherit that. Measured on the scan2d door sweep (264 scenes, 2026-12-25): with the planner's pinch band
(mapping/inflation.py), the entry's heading onto the merge point (control/entry.py) and the passage check run on
past a turn point (control/passage.py), ``turn_leads`` alone passes all 192 doors >= 0.66 m with 84 recoveries,
the narrowest 0.66 m at every angle (without the entry's merge heading: 191, 115; flags off: 181, 222; before the
pinch band: 180, 172, corner 0.68/0.72/0.70/0.68); with ``centre_runs`` too (before the merge heading) 190 with 101
recoveries, but ``centre_runs`` made a 0.66 m side door at 10 degrees / 2.5 cm (a CI scene) take 99.5 s and 11
recoveries instead of 17.5 s and none: it stays off. A robot already lined up on such an axis -- within
``LINED_UP_CELLS`` of it, heading in within ``LINED_UP_DEG``, given the heading (``start``) -- gets no turn lead and
drives straight in (``_lined_up``): the path backed it off to its turn point from 0.25 m before a corner door,
plans with and without the turn point alternated, and it went to and fro in the door's mouth for 50 s
(he_18ba005a). The autonomy gives the heading for this only until a recovery (``AStarPlanner.plan``'s
``straight_in``): a straight attempt that stalled is not repeated from the same place, the next comes in from the
turn point. Without the heading (a rule on the position alone, two cells; 66ea9b4) the door sweep lost 0.66 m at 0
degrees: the robot, 5-7 cm off the axis and askew, kept no room to line up.

Each tight run's entry (``lead_ins_and_entries``: that point, or the point ``lead_m`` out on the axis where the path
is on it already, and the axis; a turn's point and its heading onto the axis) is where the controller stops and
turns before it drives in (control/entry.py) -- only where that point has cost 0: elsewhere the turn is blocked and
the stop was a stall.
"""
from __future__ import annotations

import math

import numpy as np

from . import kernels
from .opening_axis import lethal_near, opening_axis

MIN_RUN_CELLS = 3           # a tight run this many path cells long or more is an opening (lead-in, entry)
WALL_RADIUS_M = 0.8         # the walls within this of an opening give its axis (``opening_axis``)
LEAD_RANGE = (0.5, 1.5)     # lead lengths tried, times lead_m, a cell apart: the cheapest wins, then the one
                            # farthest from lethal cells, then the nearest lead_m
LONG_LEAD = 3.0             # where no lead point in LEAD_RANGE has cost 0 (the robot cannot turn in place there),
                            # the longest clear lead up to this, times lead_m
TURN_RUN = 1.0              # a turn lead's straight run onto the opening: at least this, times lead_m ...
TURN_ANGLES_DEG = (10.0, 15.0, 20.0)     # ... the angles at which it meets the axis, shallowest first ...
TURN_MARGIN_CELLS = 1.0     # ... and its turn point this far beyond the first cell of cost 0 beside the axis
KEEP_TURN_CELLS = 2.0       # a previous path's turn is kept while its merge point lies this near the axis
TURN_LANE_CELLS = 2.0       # a path starting this near a turn's way onto the axis goes on to the merge point
LINED_UP_DEG = 5.0          # a robot on an opening's axis (within LINED_UP_CELLS) heading in this near it ...
LINED_UP_CELLS = 1.0        # ... drives straight in (5 degrees: 0.63 m of a 0.66 m door's width for the 0.58 m body)
CLEARANCE_CAP_CELLS = 4.0   # ... farther than this (0.2 m at 5 cm: ~0.5 m from a wall, where the robot may
                            # turn in place) counts the same: a longer lead is a longer path


def door_cells(cells: np.ndarray, lethal: np.ndarray, cost: np.ndarray, keep_cost: int, door_cost: int,
               radius_cells: int = 4) -> np.ndarray:
    """bool per path cell: tight, i.e. kept by pruning and a candidate for a lead-in and an entry. A cell whose
    cost byte is ``keep_cost`` or more is; one of ``door_cost`` or more only where lethal cells lie on opposite
    sides of it (within ``radius_cells``, their directions more than 120 degrees apart): between a door's jambs
    or in a narrow corridor, not beside a single wall or round a convex corner, where keeping the search's own
    cells leaves a staircase. Such a run counts only where its ``keep_cost``-deep cells make no run of
    ``MIN_RUN_CELLS`` of their own (a tighter door keeps the extent its deep cells give, and its lead-in and entry
    with it): one or two deep cells, a wall's noise, took the whole door's lead-in and entry away (a 0.70 m corner
    door at 27 degrees / 2.5 cm with ``packets``: no turn lead until the robot stood in the door's mouth, diagonal
    and boxed in, where the goal failed). Why two levels: a 0.58 m robot needs an entry along the axis of a 0.70 m
    door too, but the ramp is that deep along every wall the path skirts."""
    c = cost[cells[:, 0], cells[:, 1]]
    deep = c >= keep_cost
    door = deep.copy()
    for i in np.nonzero((c >= door_cost) & ~deep)[0]:
        v = lethal_near(lethal, cells[i], radius_cells) - cells[i]
        d = np.hypot(v[:, 0], v[:, 1])
        keep = (d > 0) & (d <= radius_cells)
        if keep.sum() < 2:
            continue
        v, d = v[keep], d[keep]
        u = v / d[:, None]
        door[i] = bool((u @ u[int(np.argmin(d))] < -0.5).any())
    out = deep.copy()
    for first, last in _tight_runs(door):          # a run with deep cells keeps its deep cells' extent ...
        deep_runs = _tight_runs(deep[first:last + 1])
        if not deep_runs or max(b - a for a, b in deep_runs) < MIN_RUN_CELLS - 1:
            out[first:last + 1] = True             # ... where they make a run of their own
    return out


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


def _lined_up(vertices: np.ndarray, end: int, axis: np.ndarray, start: tuple | None, lethal, cost, lut,
              max_mult: float) -> bool:
    """Whether the robot (``start``: its position, float cells, and heading, a unit vector) stands on the opening's
    axis before it (within ``LINED_UP_CELLS``), heads in within ``LINED_UP_DEG`` of it, and the way straight to the
    opening is clear: a turn lead there sent the robot backing 0.8 m to its turn point and forward again, to and
    fro in the door's mouth for 50 s (he_18ba005a: a corner door at 35 degrees to the grid, the robot 0.25 m from
    its jambs, square on)."""
    if start is None:
        return False
    position, heading = start
    rel = position - vertices[end]
    return (float(rel @ axis) > 0 and abs(float(rel[0] * axis[1] - rel[1] * axis[0])) <= LINED_UP_CELLS
            and float(heading @ -axis) >= math.cos(math.radians(LINED_UP_DEG))
            and _clear(lethal, cost, lut, vertices[0], vertices[end], max_mult))


def _lead(vertices: np.ndarray, end: int, step: int, axis: np.ndarray, lead_cells: float, lethal, cost, lut,
          max_mult: float, prefer: tuple | None = (), start: tuple | None = None
          ) -> tuple[int, int, np.ndarray] | None:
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
    lengths = np.arange(LEAD_RANGE[0] * lead_cells, LEAD_RANGE[1] * lead_cells + 1e-9, 1.0)
    turn_leads = step < 0 and prefer is not None          # lead-ins only; None: no turn leads (turn_leads off)
    no_turn_room = turn_leads and all(_cost_at(cost, e + axis * length) > 0 for length in lengths)
    if no_turn_room and _lined_up(vertices, end, axis, start, lethal, cost, lut, max_mult):
        return 1, end, np.zeros((0, 2))                 # on the axis, heading in: straight on, no turn lead
    if turn_leads:
        kept = _kept_turn(vertices, end, axis, lead_cells, lethal, cost, lut, max_mult, prefer)
        if kept is not None:
            return kept
    near_lethal = lethal_near(lethal, e, LEAD_RANGE[1] * lead_cells + CLEARANCE_CAP_CELLS + 2)
    best = None                         # ((cost, -clearance, |length - lead|), lo, hi, p)
    for length in lengths:
        found = _lead_at(vertices, end, step, axis, length, lethal, cost, lut, max_mult)
        if found is not None:
            lo, hi, p, p_cost = found
            rank = (p_cost, -_clearance(near_lethal, p, CLEARANCE_CAP_CELLS), abs(length - lead_cells))
            if best is None or rank < best[0]:
                best = (rank, lo, hi, p)
    if no_turn_room and (best is None or best[0][0] > 0):
        # no point in the usual range where the robot may turn in place (whether or not the robot is nearer the
        # door than that range): a door beside a wall that runs on along its axis (a jamb flush with a room's
        # side wall). A turn point beside the axis, merging onto it at a shallow angle ...
        turn = _turn_lead(vertices, end, axis, lead_cells, lethal, cost, lut, max_mult)
        if turn is not None:
            return turn
    if best is not None and best[0][0] > 0:
        # ... else the longest straight run, no costlier, up to LONG_LEAD, for DWA to line up on before the door
        for length in np.arange(LONG_LEAD * lead_cells, LEAD_RANGE[1] * lead_cells, -1.0):
            found = _lead_at(vertices, end, step, axis, length, lethal, cost, lut, max_mult)
            if found is not None and found[3] <= best[0][0]:
                return found[:3]
    return None if best is None else best[1:]


def _turn_lead(vertices: np.ndarray, end: int, axis: np.ndarray, lead_cells: float, lethal, cost, lut,
               max_mult: float) -> tuple[int, int, np.ndarray] | None:
    """A lead-in (lo, hi, [turn point, merge point]) for an opening whose axis has no point where the robot may
    turn in place: the merge point E on the axis a straight run of ``TURN_RUN`` times ``lead_m`` or more before
    the opening, and the turn point T beside the axis, where the cost is 0, from which the path meets the axis at
    E at one of ``TURN_ANGLES_DEG`` (a corner door: the robot turns in place at T, then rounds the shallow bend
    at E with the body clear of the wall it runs along; arriving square at E, it had to turn there, nose to the
    wall, and stalled). The vertices between the opening and the first one farther out than T become [T, E];
    where none is (the robot is nearer the door than T), T is reached from the path's start: the path backs off
    to line up. The shallowest angle that has a clear T, and of those the shortest path; None where none has."""
    e = vertices[end]
    along_of = (vertices - e) @ axis
    best: dict[float, tuple] = {}                   # per angle: (length, lo, hi, points)
    for run in np.arange(TURN_RUN * lead_cells, LONG_LEAD * lead_cells + 1e-9, 1.0):
        merge = e + axis * run
        if not (_on_grid(merge, lethal.shape) and _on_free_cells(lethal, e, merge)):
            break                                   # a longer run holds this one
        for side in (1.0, -1.0):
            normal = side * np.array([-axis[1], axis[0]])
            for angle in TURN_ANGLES_DEG:
                back = 1.0 / math.tan(math.radians(angle))
                for offset in np.arange(1.0, 2 * CLEARANCE_CAP_CELLS + 1e-9, 1.0):
                    turn = merge + axis * (offset * back) + normal * offset
                    if not _on_grid(turn, lethal.shape) or _cost_at(cost, turn) != 0:
                        continue
                    offset += TURN_MARGIN_CELLS             # the first cost-0 cell is a turn with no room to spare
                    turn = merge + axis * (offset * back) + normal * offset
                    if not _on_grid(turn, lethal.shape) or _cost_at(cost, turn) != 0:
                        break
                    if not _clear(lethal, cost, lut, merge, turn, max_mult):
                        break                       # farther out along this line is behind the same block
                    anchor = _turn_anchor(vertices, end, along_of, float((turn - e) @ axis), turn, lethal, cost,
                                          lut, max_mult)
                    if anchor is not None:
                        length = (float(np.hypot(*(vertices[anchor] - turn))) + float(np.hypot(*(turn - merge)))
                                  + run)
                        if angle not in best or length < best[angle][0] - 1e-9:
                            best[angle] = (length, *_from_start(vertices, anchor, end, turn, merge))
                    break                           # the nearest cost-0 point on this line is the one
    for angle in TURN_ANGLES_DEG:
        if angle in best:
            return best[angle][1:]
    return None


def _turn_anchor(vertices: np.ndarray, end: int, along_of: np.ndarray, turn_along: float, turn: np.ndarray, lethal,
                 cost, lut, max_mult: float) -> int | None:
    """The vertex a turn point is reached from: the last one before the opening at least as far out along the
    axis (``along_of``, per vertex), else the path's start (it backs off); None where that segment is not
    clear."""
    beyond = np.nonzero(along_of[:end] >= turn_along)[0]
    anchor = int(beyond[-1]) if len(beyond) else 0
    return anchor if _clear(lethal, cost, lut, turn, vertices[anchor], max_mult) else None


def _from_start(vertices: np.ndarray, anchor: int, end: int, turn: np.ndarray, merge: np.ndarray
                ) -> tuple[int, int, np.ndarray]:
    """The edit for a turn lead: [turn point, merge point] after the anchor, or the merge point alone where the
    path backs off to the turn point from its start while its start already lies on the way from the turn point
    to the merge point (within ``TURN_LANE_CELLS`` of it): the robot, having turned there, drove back to it at
    every replan and to and fro before the door."""
    if anchor == 0:
        d = merge - turn
        t = float((vertices[0] - turn) @ d) / max(float(d @ d), 1e-12)
        off = float(np.hypot(*(vertices[0] - (turn + min(max(t, 0.0), 1.0) * d))))
        if t > 0.0 and off <= TURN_LANE_CELLS:
            return 1, end, np.array([merge])
    return anchor + 1, end, np.array([turn, merge])


def _kept_turn(vertices: np.ndarray, end: int, axis: np.ndarray, lead_cells: float, lethal, cost, lut,
               max_mult: float, prefer: tuple) -> tuple[int, int, np.ndarray] | None:
    """The first of ``prefer`` (turn points and merge points of the previous path, cell coordinates) that still
    serves this opening: its merge point on the axis (within ``KEEP_TURN_CELLS``) before the opening, at least
    ``TURN_RUN`` lead lengths out, its turn point of cost 0, all three segments clear. Why: from one replan to the
    next the opening's first cell and axis move a cell or a degree, the turn point moved 0.3-0.6 m or the turn lead
    came and went, and the robot, approaching one turn point, turned for another (a 0.60 m corner door took 72 s
    to refuse)."""
    e = vertices[end]
    along_of = (vertices - e) @ axis
    normal = np.array([-axis[1], axis[0]])
    for turn, merge in prefer:
        turn, merge = np.asarray(turn, dtype=np.float64), np.asarray(merge, dtype=np.float64)
        if abs(float((merge - e) @ normal)) > KEEP_TURN_CELLS or \
                float((merge - e) @ axis) < TURN_RUN * lead_cells - 1:
            continue
        if _cost_at(cost, turn) != 0 or not (_on_free_cells(lethal, e, merge)
                                             and _clear(lethal, cost, lut, merge, turn, max_mult)):
            continue
        anchor = _turn_anchor(vertices, end, along_of, float((turn - e) @ axis), turn, lethal, cost, lut, max_mult)
        if anchor is not None:
            return _from_start(vertices, anchor, end, turn, merge)
    return None


def _centre_run(vertices: np.ndarray, first: int, last: int, axis: np.ndarray, lethal, cost, lut,
                max_mult: float) -> None:
    """Move a straight tight run's vertices (in place) onto the opening's centre line: the search's cells wander
    from one side of a door's few free cells to the other (a corner door's path ran 4.5 cm off its middle, a
    0.66 m door's whole margin, and DWA, tracking it, arrived nose-in beside a jamb), and the leads placed from
    them inherit that. The centre line: per vertex, the middle between the nearest lethal cell on either side
    across the axis (within half a cell along it), the median over the run; where a side has none within
    ``2 * CLEARANCE_CAP_CELLS`` (an open side) the run is left as it is, and so it is where a moved vertex would
    be lethal or a moved segment not clear."""
    run = vertices[first:last + 1]
    normal = np.array([-axis[1], axis[0]])
    reach = 2 * CLEARANCE_CAP_CELLS
    pts = lethal_near(lethal, run.mean(axis=0), reach + float(np.hypot(*(run[-1] - run[0]))) / 2 + 1)
    if len(pts) == 0:
        return
    middles = []
    for v in run:
        rel = pts - v
        across, along = rel @ normal, rel @ axis
        near = np.abs(along) <= 0.5
        left, right = across[near & (across > 0)], across[near & (across < 0)]
        if not len(left) or not len(right) or left.min() > reach or -right.max() > reach:
            return
        middles.append(float((v - run[0]) @ normal) + 0.5 * (left.min() + right.max()))
    line = run[0] + normal * float(np.median(middles))
    moved = line + np.outer((run - line) @ axis, axis)
    if not all(_on_grid(m, lethal.shape) for m in moved):
        return
    cells = np.rint(moved).astype(np.int64)
    if lethal[cells[:, 0], cells[:, 1]].any():
        return
    ends = [vertices[first - 1]] if first > 0 else []
    ends_after = [vertices[last + 1]] if last + 1 < len(vertices) else []
    chain = np.array(ends + list(moved) + ends_after)
    if all(_clear(lethal, cost, lut, a, b, max_mult) for a, b in zip(chain[:-1], chain[1:])):
        vertices[first:last + 1] = moved


def _on_grid(p: np.ndarray, shape: tuple[int, int]) -> bool:
    """Whether the cell coordinates ``p`` (iy, ix) lie on a grid of ``shape``."""
    return 0 <= p[0] <= shape[0] - 1 and 0 <= p[1] <= shape[1] - 1


def _on_free_cells(lethal: np.ndarray, a: np.ndarray, b: np.ndarray) -> bool:
    """Whether the segment's points, a quarter cell apart, all lie in cells that are not lethal: the search's own
    test, which squeezes diagonally between two lethal cells, as a door's axis at 45 degrees to the grid runs
    (``kernels.segment_clear`` refuses every corner it passes there)."""
    n = max(2, int(math.ceil(4.0 * float(np.hypot(*(b - a))))) + 1)
    cells = np.rint(a + np.linspace(0.0, 1.0, n)[:, None] * (b - a)).astype(np.int64)
    return not bool(lethal[cells[:, 0], cells[:, 1]].any())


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
    n, e = len(vertices), vertices[end]
    p = e + axis * length
    if not _on_grid(p, lethal.shape):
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
                         lut: np.ndarray, lead_m: float, resolution_m: float, axis_cells: int = 6,
                         prefer_turns: tuple | None = None, turns_out: list | None = None, centre: bool = False,
                         start: tuple[np.ndarray, np.ndarray] | None = None
                         ) -> tuple[np.ndarray, list[tuple[np.ndarray, np.ndarray]]]:
    """``add_lead_ins``'s vertices, and the entries: per tight run, (point, axis) in cell coordinates, the point
    ``lead_m`` out before the opening on its axis (the lead-in point where one was added) and the axis pointing
    into the opening. The controller stops there and turns onto the axis before it drives in
    (control/entry.py). ``prefer_turns``: the previous path's turn leads, (turn point, merge point) in cell
    coordinates, kept where they still serve (``_kept_turn``), None (the default) for no turn leads at all; the
    turn leads used are appended to ``turns_out``. ``centre``: straight tight runs onto their centre lines first
    (``_centre_run``). ``start``: the robot at the path's start, its position (float cells) and heading (a unit vector,
    iy, ix); with it a robot already lined up on a turn-lead opening's axis drives straight in (``_lined_up``)."""
    out = vertices.astype(np.float64)
    runs = [r for r in _tight_runs(tight) if r[1] - r[0] >= MIN_RUN_CELLS - 1]
    if lead_m <= 0 or len(vertices) < 3 or not runs:
        return out, []
    radius = WALL_RADIUS_M / resolution_m
    max_mult = float(lut[np.isfinite(lut)].max())
    lead_cells = lead_m / resolution_m
    edits: list[tuple[int, int, np.ndarray]] = []
    entries: list[tuple[np.ndarray, np.ndarray]] = []
    axes = []
    for first, last in runs:                 # every run onto its centre line first: the leads join the moved runs
        run = out[first:last + 1]
        back = -opening_axis(lethal, run[:axis_cells], radius)
        on = opening_axis(lethal, run[-axis_cells:], radius)
        if centre and float(on @ -back) > math.cos(math.radians(10.0)):    # a straight opening: its centre line
            _centre_run(out, first, last, on, lethal, cost, lut, max_mult)
        axes.append((back, on))
    for (first, last), (back, on) in zip(runs, axes):
        lead_in = _lead(out, first, -1, back, lead_cells, lethal, cost, lut, max_mult, prefer_turns,
                        start if first == runs[0][0] else None)
        led = lead_in is not None and len(lead_in[2]) > 0
        point, into = (lead_in[2] if led else out[first] + back * lead_cells), -back
        if point.ndim == 2 and len(point) == 1:      # on the way from a turn point: the merge point, no entry
            point = point[0]
        elif point.ndim == 2:                # a turn lead: the entry is its turn point, towards the merge point
            if turns_out is not None:
                turns_out.append((point[0].copy(), point[1].copy()))
            point, into = point[0], (point[1] - point[0]) / float(np.hypot(*(point[1] - point[0])))
        if _cost_at(cost, point) == 0 and (led or lead_in is None):   # the robot may turn in place there (cost 0:
            entries.append((point, into))   # beyond the circumscribed radius); elsewhere a stop to turn is a stop
                                            # to stall. Lined up (an empty lead): no stop, it lies behind the robot
        for edit in (lead_in, _lead(out, last, +1, on, lead_cells, lethal, cost, lut, max_mult)):
            if edit is not None and (not edits or edit[0] > edits[-1][1]):    # keeps the last one's end vertex
                edits.append(edit)
    if not edits:
        return out, entries
    parts, i = [], 0
    for lo, hi, p in edits:
        parts.extend(out[i:lo])
        parts.extend(p if p.ndim == 2 else [p])
        i = hi
    parts.extend(out[i:])
    return np.asarray(parts, dtype=np.float64), entries
