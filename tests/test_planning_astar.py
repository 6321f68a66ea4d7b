"""A*: optimality against a brute-force Dijkstra, typed failures, pruning, bounds."""
from __future__ import annotations

import heapq
import math
from dataclasses import replace

import numpy as np
import pytest

from runtime.config import ConfigError, from_dict
from runtime.mapping.layers import snapshot_from_tri
from runtime.mapping.snapshot import FREE, OCCUPIED, UNKNOWN, GridGeometry, MapSnapshot
from runtime.planning import (AStarPlanner, GoalOccupied, NoPathFound, PlannerConfig, PlannerTimedOut,
                              StartOccupied, cost_lut, plan)
from runtime.planning import kernels

RES = 0.05


def make_snapshot(tri: np.ndarray, res: float = RES, stamp_s: float = 3.0) -> MapSnapshot:
    """The map stage's own layers (inflation by 0.29 + 0.02 m, ramp to 0.42 m, 254/255 codes)."""
    geo = GridGeometry(res, 0.0, 0.0, *tri.shape)
    return snapshot_from_tri(tri, geo, (0.0, 0.0), 0.0, stamp_s=stamp_s)


def raw_snapshot(lethal: np.ndarray, cost: np.ndarray, res: float = RES) -> MapSnapshot:
    """A snapshot with hand-set layers (for grids too small for real inflation)."""
    tri = np.where(cost == 255, UNKNOWN, FREE).astype(np.uint8)
    geo = GridGeometry(res, 0.0, 0.0, *lethal.shape)
    zeros = np.zeros(lethal.shape, np.float32)
    return MapSnapshot(0.0, geo, tri, zeros, lethal, cost, zeros, (0.0, 0.0), 0.0)


def centre(iy: int, ix: int, res: float = RES) -> tuple[float, float]:
    return ((ix + 0.5) * res, (iy + 0.5) * res)


def dijkstra(lethal: np.ndarray, cost: np.ndarray, lut: np.ndarray, start, goal) -> float:
    """Plain heapq Dijkstra over the same move model (8-connected, diagonal squeezes allowed); cost in cells."""
    h, w = lethal.shape

    def ok(y, x):
        return 0 <= y < h and 0 <= x < w and not lethal[y, x] and math.isfinite(lut[cost[y, x]])

    best = {start: 0.0}
    queue = [(0.0, start)]
    while queue:
        d, (y, x) = heapq.heappop(queue)
        if (y, x) == goal:
            return d
        if d > best[(y, x)]:
            continue
        for dy in (-1, 0, 1):
            for dx in (-1, 0, 1):
                ny, nx = y + dy, x + dx
                if (dy, dx) == (0, 0) or not ok(ny, nx):
                    continue
                nd = d + (math.sqrt(2.0) if dy and dx else 1.0) * lut[cost[ny, nx]]
                if nd < best.get((ny, nx), math.inf):
                    best[(ny, nx)] = nd
                    heapq.heappush(queue, (nd, (ny, nx)))
    return math.inf


def random_grid(rng: np.random.Generator, shape=(24, 24), p_wall=0.25, p_unknown=0.1):
    lethal = rng.random(shape) < p_wall
    cost = rng.integers(0, 253, size=shape).astype(np.uint8)
    cost[rng.random(shape) < p_unknown] = 255
    cost[lethal] = 254
    return lethal, cost


def test_matches_brute_force_dijkstra_on_random_grids():
    rng = np.random.default_rng(7)
    checked = 0
    for trial in range(60):
        lethal, cost = random_grid(rng)
        config = PlannerConfig(unknown_traversable=bool(trial % 2), cost_weight=float(trial % 4), prune=False)
        lut = cost_lut(config)
        free = np.argwhere(~lethal & np.isfinite(lut[cost]))
        s, g = (tuple(int(v) for v in free[i]) for i in rng.choice(len(free), 2, replace=False))
        truth = dijkstra(lethal, cost, lut, s, g)
        snap = raw_snapshot(lethal, cost)
        if math.isinf(truth):
            with pytest.raises(NoPathFound):
                plan(snap, centre(*s), centre(*g), config)
            continue
        path = plan(snap, centre(*s), centre(*g), config)
        assert path.extra["cost_m"] == pytest.approx(truth * RES, rel=1e-5)
        # the unpruned path is a chain of 8-connected passable cells whose step costs add up to cost_m
        cells = np.stack(snap.geometry.cells_of(path.xy_m[1:-1]), axis=1) if len(path.xy_m) > 2 else None
        if cells is not None:
            assert np.abs(np.diff(cells, axis=0)).max() <= 1
            assert not lethal[cells[:, 0], cells[:, 1]].any()
        checked += 1
    assert checked >= 25


def test_known_shortest_path_around_a_wall():
    # 20x20 free grid, wall at column 10 from row 0 to row 15: the path must go over its top end (row 16+).
    lethal = np.zeros((20, 20), bool)
    lethal[0:16, 10] = True
    cost = np.zeros((20, 20), np.uint8)
    cost[lethal] = 254
    path = plan(raw_snapshot(lethal, cost), centre(2, 2), centre(2, 18), PlannerConfig(prune=False))
    # optimal: (2,2) -> (15,9) is 7 diagonal + 6 straight moves; (15,9) -> (16,10) -> (15,11) squeeze diagonally
    # past the lethal column's end (the shared connectivity rule: lethal cells are inflation, not walls); then the
    # mirror image down to (2,18): 16*sqrt2 + 12 cells.
    assert path.extra["cost_m"] == pytest.approx((16 * math.sqrt(2) + 12) * RES, rel=1e-6)
    ys = np.floor(path.xy_m[:, 1] / RES)
    assert ys.max() >= 16


def test_open_space_path_is_straight_after_pruning():
    tri = np.full((60, 60), FREE, np.uint8)
    snap = make_snapshot(tri)
    path = plan(snap, (0.4, 0.4), (2.6, 1.5))
    assert path.xy_m.shape == (2, 2)
    assert path.xy_m[0] == pytest.approx((0.4, 0.4)) and path.xy_m[-1] == pytest.approx((2.6, 1.5))
    assert path.extra["length_m"] == pytest.approx(math.hypot(2.2, 1.1))
    assert path.stamp_s == snap.stamp_s and path.frame == "odom"


def test_pruned_path_stays_clear_and_shorter():
    tri = np.full((80, 80), FREE, np.uint8)
    tri[0:55, 40] = OCCUPIED
    tri[25:80, 20] = OCCUPIED
    snap = make_snapshot(tri)
    start, goal = (0.5, 3.5), (3.5, 0.5)
    raw = plan(snap, start, goal, PlannerConfig(prune=False))
    pruned = plan(snap, start, goal)
    assert len(pruned.xy_m) < len(raw.xy_m) / 5
    assert pruned.extra["length_m"] <= raw.extra["length_m"] + 1e-9
    lut = cost_lut(PlannerConfig())
    cells = [snap.geometry.cell_of(*p) for p in pruned.xy_m]
    for (y0, x0), (y1, x1) in zip(cells, cells[1:]):
        assert kernels.segment_clear(snap.lethal, snap.cost, lut, y0, x0, y1, x1, np.inf)
    # dense samples along the polyline never touch a lethal cell
    for a, b in zip(pruned.xy_m, pruned.xy_m[1:]):
        t = np.linspace(0, 1, 200)[:, None]
        iy, ix = snap.geometry.cells_of(a + t * (b - a))
        assert not snap.lethal[iy, ix].any()


def test_pruning_does_not_cut_through_the_inflation_ramp():
    # a wall with a free end: the cost-aware path rounds the end at a distance; a shortcut hugging the wall's
    # end would be shorter but costlier, and pruning must not take it
    tri = np.full((80, 80), FREE, np.uint8)
    tri[0:50, 40] = OCCUPIED
    snap = make_snapshot(tri)
    config = PlannerConfig(cost_weight=10.0)
    raw = plan(snap, (0.5, 0.5), (3.5, 0.5), replace(config, prune=False))
    pruned = plan(snap, (0.5, 0.5), (3.5, 0.5), config)

    def worst_cost(xy):
        pts = np.concatenate([a + np.linspace(0, 1, 100)[:, None] * (b - a) for a, b in zip(xy, xy[1:])])
        iy, ix = snap.geometry.cells_of(pts)
        return int(snap.cost[iy, ix].max())

    assert worst_cost(pruned.xy_m) <= worst_cost(raw.xy_m)
    assert len(pruned.xy_m) < len(raw.xy_m)


def test_segment_clear_checks_both_cells_at_a_corner():
    lethal = np.zeros((5, 5), bool)
    cost = np.zeros((5, 5), np.uint8)
    lut = cost_lut(PlannerConfig())
    assert kernels.segment_clear(lethal, cost, lut, 0, 0, 4, 4, np.inf)
    lethal[1, 2] = True                      # touches the diagonal only at a corner
    assert not kernels.segment_clear(lethal, cost, lut, 0, 0, 4, 4, np.inf)
    assert kernels.segment_clear(lethal, cost, lut, 0, 0, 0, 4, np.inf)


def test_cost_ramp_pushes_path_away_from_walls():
    tri = np.full((60, 100), FREE, np.uint8)
    tri[0, :] = OCCUPIED                     # a wall along the bottom edge
    snap = make_snapshot(tri)
    near = (0.4, 0.4)                        # 0.375 m from the wall centres: on the ramp
    for weight, expect_away in ((0.0, False), (20.0, True)):
        path = plan(snap, near, (4.6, 0.4), PlannerConfig(cost_weight=weight, prune=False))
        assert bool(path.xy_m[:, 1].max() > 0.45) is expect_away


def test_unknown_traversable_or_not():
    tri = np.full((40, 40), FREE, np.uint8)
    tri[:, 18:22] = UNKNOWN                  # an unknown band splits the grid
    snap = make_snapshot(tri)
    with pytest.raises(NoPathFound) as err:
        plan(snap, (0.5, 1.0), (1.5, 1.0), PlannerConfig(unknown_traversable=False))
    assert err.value.expansions > 0
    path = plan(snap, (0.5, 1.0), (1.5, 1.0), PlannerConfig(unknown_traversable=True, unknown_cost=1.0))
    assert path.extra["cost_m"] > path.extra["length_m"]      # 4 unknown cells cost double


def test_start_and_goal_failures_say_why():
    tri = np.full((40, 40), FREE, np.uint8)
    tri[20, 20] = OCCUPIED
    tri[0:5, 0:5] = UNKNOWN
    snap = make_snapshot(tri)
    with pytest.raises(StartOccupied) as e:
        plan(snap, (1.02, 1.02), (1.8, 1.8))
    assert e.value.reason == "lethal" and e.value.start_cell == (20, 20)
    with pytest.raises(GoalOccupied) as e:
        plan(snap, (1.8, 1.8), (1.0, 1.1))
    assert e.value.reason == "lethal"
    with pytest.raises(GoalOccupied) as e:
        plan(snap, (1.8, 1.8), (0.1, 0.1))
    assert e.value.reason == "unknown"
    with pytest.raises(StartOccupied) as e:
        plan(snap, (-1.0, 0.5), (1.8, 1.8))
    assert e.value.reason == "outside_grid"
    with pytest.raises(GoalOccupied) as e:
        plan(snap, (1.8, 1.8), (5.0, 0.5))
    assert e.value.reason == "outside_grid" and "outside grid" in str(e.value)


def test_start_escape_steps_out_of_the_inflation():
    tri = np.full((40, 40), FREE, np.uint8)
    tri[20, 20] = OCCUPIED
    snap = make_snapshot(tri)
    start = (1.025 + 0.26, 1.025)            # 0.25 m from the obstacle's centre: lethal, the edge is 0.295 m away
    with pytest.raises(StartOccupied):
        plan(snap, start, (1.8, 1.8))
    path = plan(snap, start, (1.8, 0.2), PlannerConfig(start_escape_radius_m=0.1))
    assert path.xy_m[0] == pytest.approx(start)
    first = snap.geometry.cell_of(*path.xy_m[1])
    assert not snap.lethal[first]


def test_max_expansions_and_deadline_bound_the_search():
    tri = np.full((100, 100), FREE, np.uint8)
    snap = make_snapshot(tri)
    with pytest.raises(PlannerTimedOut) as e:
        plan(snap, (0.5, 0.5), (4.5, 4.5), PlannerConfig(max_expansions=50))
    assert e.value.reason == "max_expansions" and e.value.expansions == 50
    calls = []

    def expired() -> bool:
        calls.append(1)
        return len(calls) >= 3

    with pytest.raises(PlannerTimedOut) as e:
        plan(snap, (0.5, 0.5), (4.5, 4.5), PlannerConfig(deadline_check_every=10), expired=expired)
    assert e.value.reason == "deadline" and e.value.expansions == 30
    # the same query with room to finish: the deadline is polled but never fires
    path = plan(snap, (0.5, 0.5), (4.5, 4.5), PlannerConfig(deadline_check_every=10), expired=lambda: False)
    assert path.extra["expansions"] > 30


def test_planner_reuses_buffers_without_leaking_state():
    rng = np.random.default_rng(3)
    planner = AStarPlanner(PlannerConfig(prune=False, unknown_traversable=True))
    lut = cost_lut(planner.config)
    for shape in ((20, 20), (20, 20), (30, 17), (30, 17)):
        lethal, cost = random_grid(rng, shape, p_wall=0.15)
        free = np.argwhere(~lethal)
        s, g = tuple(free[0]), tuple(free[-1])
        truth = dijkstra(lethal, cost, lut, s, g)
        if math.isinf(truth):
            continue
        path = planner.plan(raw_snapshot(lethal, cost), centre(*s), centre(*g))
        assert path.extra["cost_m"] == pytest.approx(truth * RES, rel=1e-5)


def test_heuristic_weight_trades_optimality_for_expansions():
    tri = np.full((120, 120), FREE, np.uint8)
    tri[10:110, 60] = OCCUPIED
    snap = make_snapshot(tri)
    exact = plan(snap, (0.5, 3.0), (5.5, 3.0), PlannerConfig(prune=False))
    greedy = plan(snap, (0.5, 3.0), (5.5, 3.0), PlannerConfig(prune=False, heuristic_weight=2.0))
    assert greedy.extra["expansions"] < exact.extra["expansions"]
    assert exact.extra["cost_m"] <= greedy.extra["cost_m"] <= 2.0 * exact.extra["cost_m"]


def test_config_from_toml_table_and_validation():
    cfg = from_dict(PlannerConfig, {"unknown_traversable": True, "max_expansions": 1000})
    assert cfg.unknown_traversable and cfg.max_expansions == 1000
    with pytest.raises(ConfigError, match="heuristic_weight"):
        from_dict(PlannerConfig, {"heuristic_weight": 0.5})
    with pytest.raises(ConfigError, match="max_expanshuns: unknown key"):
        from_dict(PlannerConfig, {"max_expanshuns": 3})


def _door_scene() -> MapSnapshot:
    """A wall at x in [2.0, 2.15) with an 11-cell door (y in [1.75, 2.3): one passable row, y = 2.025, its axis)."""
    tri = np.full((80, 80), FREE, np.uint8)
    tri[:, 40:43] = OCCUPIED
    tri[35:46, 40:43] = FREE
    return make_snapshot(tri)


def _straight_before(path_xy: np.ndarray, face_x: float, axis_y: float, tol: float = 0.02) -> float:
    """How far before the face the path runs on the door's axis without a break (1 cm samples)."""
    pts = np.vstack([a + np.linspace(0, 1, max(2, int(np.hypot(*(b - a)) / 0.01)))[:, None] * (b - a)
                     for a, b in zip(path_xy, path_xy[1:])])
    before = pts[pts[:, 0] < face_x]
    off = np.abs(before[:, 1] - axis_y) > tol
    last_off = np.flatnonzero(off)
    start_x = before[last_off[-1] + 1, 0] if last_off.size else before[0, 0]
    return face_x - start_x


def test_lead_in_meets_a_tight_doors_axis_before_it():
    snap = _door_scene()
    start, goal = (1.2, 3.2), (3.2, 2.025)
    led = plan(snap, start, goal)
    plain = plan(snap, start, goal, PlannerConfig(lead_in_m=0.0))
    assert _straight_before(plain.xy_m, 2.0, 2.025) < 0.3          # the shortcut reaches the axis at the door
    assert _straight_before(led.xy_m, 2.0, 2.025) >= 0.5           # the lead-in: half a metre on it first
    lut = cost_lut(PlannerConfig())
    cells = [snap.geometry.cell_of(*p) for p in led.xy_m]
    for (y0, x0), (y1, x1) in zip(cells, cells[1:]):
        assert kernels.segment_clear(snap.lethal, snap.cost, lut, y0, x0, y1, x1, np.inf)
    assert led.extra["length_m"] < plain.extra["length_m"] + 0.3  # a detour of centimetres, not a loop
    beyond = led.xy_m[led.xy_m[:, 0] > 2.15]                        # the lead-out: straight on past the far face
    assert np.abs(beyond[beyond[:, 0] < 2.6, 1] - 2.025).max() < 0.02


def test_no_lead_in_on_the_axis_and_every_lead_in_is_clear():
    snap = _door_scene()
    on_axis = plan(snap, (0.8, 2.025), (3.2, 2.025))
    assert len(on_axis.xy_m) == len(plan(snap, (0.8, 2.025), (3.2, 2.025), PlannerConfig(lead_in_m=0.0)).xy_m)
    lut = cost_lut(PlannerConfig())
    rng = np.random.default_rng(5)
    added = 0
    for _ in range(40):                        # clutter where lead-ins go: they bend round it or are left out
        tri = snap.tri.copy()
        for _ in range(3):
            y, x = int(rng.integers(20, 60)), int(rng.integers(18, 38))
            tri[y:y + int(rng.integers(1, 6)), x:x + int(rng.integers(1, 6))] = OCCUPIED
        s2 = make_snapshot(tri)
        try:
            led = plan(s2, (0.6, 3.4), (3.2, 2.025))
        except NoPathFound:
            with pytest.raises(NoPathFound):   # post-processing never turns a path into no path, nor back
                plan(s2, (0.6, 3.4), (3.2, 2.025), PlannerConfig(lead_in_m=0.0))
            continue
        plain = plan(s2, (0.6, 3.4), (3.2, 2.025), PlannerConfig(lead_in_m=0.0))
        added += len(led.xy_m) != len(plain.xy_m) or not np.array_equal(led.xy_m, plain.xy_m)
        cells = [s2.geometry.cell_of(*p) for p in led.xy_m]
        old = {s2.geometry.cell_of(*p) for p in plain.xy_m}
        for (y0, x0), (y1, x1) in zip(cells[1:], cells[2:]):       # the exact start may sit off its cell centre
            if (y0, x0) not in old or (y1, x1) not in old:         # a lead-in's segment (the search's own
                assert kernels.segment_clear(s2.lethal, s2.cost, lut, y0, x0, y1, x1, np.inf)   # may squeeze)
    assert added > 10                          # most scenes did get a lead-in


def _side_door_scene() -> MapSnapshot:
    """A 1.0 m corridor (y in [1.0, 2.0), centre line y = 1.5) with a 0.65 m door in its upper wall (x in
    [2.5, 3.15), wall y in [2.0, 2.15)) into a room above."""
    tri = np.full((100, 100), OCCUPIED, np.uint8)
    tri[20:40, 2:98] = FREE
    tri[40:43, 50:63] = FREE
    tri[43:98, 30:90] = FREE
    return make_snapshot(tri)


def test_a_side_door_s_entry_lies_where_the_robot_may_turn_in_place_facing_along_the_door():
    """The door entry (control/entry.py) stops the robot where the path names it: on the door's axis, near the
    corridor's centre line, where the circumscribed circle (+ 2 cm padding) clears every wall -- not 10-15 cm
    towards the door, where the lead length from the tight run's first cell used to put it and where the robot
    cannot turn -- and facing into the door."""
    from runtime.robot import RobotGeometry
    snap = _side_door_scene()
    config = PlannerConfig(prune_keep_cost=130)    # the door's middle costs 142 here: tight (a mapped 0.66 m
    walls = np.argwhere(snap.tri == OCCUPIED)     # door's cells are noisier, and cost more)
    for start in ((0.6, 1.5), (0.6, 1.42), (1.2, 1.58), (0.4, 1.3)):
        path = plan(snap, start, (2.825, 3.5), config)
        entries = path.extra["entries"]
        assert len(entries) == 1, entries
        x, y, yaw = entries[0]
        assert abs(y - 1.5) <= 0.1 and abs(x - 2.825) <= 0.03, entries
        assert abs(yaw - math.pi / 2) <= 0.05
        gap_x = np.maximum(np.abs(x - (walls[:, 1] + 0.5) * RES) - RES / 2, 0.0)   # to the cells' edges
        gap_y = np.maximum(np.abs(y - (walls[:, 0] + 0.5) * RES) - RES / 2, 0.0)
        assert np.hypot(gap_x, gap_y).min() >= RobotGeometry().circumscribed_radius_m + 0.02, entries
        xy = path.xy_m
        assert np.hypot(xy[:, 0] - x, xy[:, 1] - y).min() < 1e-9      # the lead-in point is the entry: on the path


def test_no_entry_where_the_path_meets_no_tight_opening():
    tri = np.full((60, 60), FREE, np.uint8)
    assert plan(make_snapshot(tri), (0.5, 0.5), (2.5, 2.5)).extra["entries"] == ()


def test_a_070_m_door_gets_an_entry_and_a_lead_in_but_a_path_along_one_wall_or_round_a_corner_does_not():
    """``door_keep_cost`` (lead_in.door_cells): a door under ~0.73 m is tight though its middle is shallower in
    the ramp than ``prune_keep_cost`` -- it has lethal cells on both sides; a wall the path skirts or a convex
    corner it rounds, at the same depth, has them on one side only."""
    tri = np.full((80, 80), FREE, np.uint8)
    tri[:, 40:43] = OCCUPIED
    tri[34:48, 40:43] = FREE                                  # a 14-cell (0.70 m) door, axis y = 2.05
    snap = make_snapshot(tri)
    path = plan(snap, (1.2, 3.2), (3.2, 1.4))
    assert len(path.extra["entries"]) == 1
    x, y, yaw = path.extra["entries"][0]
    assert abs(y - 2.05) <= 0.05 and x < 2.0 and abs(yaw) <= 0.05
    assert _straight_before(path.xy_m, 2.0, 2.05, tol=0.03) >= 0.4
    off = plan(snap, (1.2, 3.2), (3.2, 1.4), PlannerConfig(door_keep_cost=256))
    assert off.extra["entries"] == ()                          # without it the door is not tight
    corner = np.full((80, 80), FREE, np.uint8)
    corner[40:80, 40:80] = OCCUPIED                             # a convex corner at (2.0, 2.0)
    round_it = plan(make_snapshot(corner), (1.5, 3.6), (3.6, 1.5))
    assert round_it.extra["entries"] == ()
    assert np.array_equal(round_it.xy_m, plan(make_snapshot(corner), (1.5, 3.6), (3.6, 1.5),
                                              PlannerConfig(door_keep_cost=256)).xy_m)   # pruned as before


def _corner_door_scene() -> MapSnapshot:
    """A wall at x in [2.0, 2.15) whose 14-cell (0.70 m) door lies in the corner: its lower jamb is the rooms'
    common lower wall (y < 0.5), one straight face through both rooms; axis y = 0.85."""
    tri = np.full((80, 80), FREE, np.uint8)
    tri[:10, :] = OCCUPIED
    tri[24:, 40:43] = OCCUPIED
    return make_snapshot(tri)


def _axis_error_deg(walls, angle_deg: float, lean_rad: float) -> float:
    """``opening_axis`` on walls turned ``angle_deg`` to the grid, ``walls(along, across)`` giving the lethal
    cells about (30, 30), from a search staircase leaning ``lean_rad`` off the true axis: the error in degrees."""
    from runtime.planning.opening_axis import opening_axis
    a = math.radians(angle_deg)
    yy, xx = np.mgrid[0:60, 0:60].astype(np.float64)
    along = (xx - 30) * math.cos(a) + (yy - 30) * math.sin(a)
    across = -(xx - 30) * math.sin(a) + (yy - 30) * math.cos(a)
    t = np.arange(-8, 1)[:, None]
    staircase = np.rint(30 + t * np.array([math.sin(a + lean_rad), math.cos(a + lean_rad)])).astype(np.float64)
    axis = opening_axis(walls(along, across), staircase, 16.0)
    return abs((math.degrees(math.atan2(axis[0], axis[1])) - angle_deg + 180) % 360 - 180)


@pytest.mark.parametrize("angle_deg", [0.0, 10.0, 27.0, 45.0, 63.0, 80.0])
def test_the_axis_of_a_door_in_a_corner_comes_from_both_walls_at_any_angle(angle_deg):
    """An L of walls (a door's wall and the side wall its jamb is flush with) is no single line, so the line fit
    reads it as clutter; ``opening_axis`` then takes the walls' common square orientation, not the search's
    staircase (18 degrees off on a corner door at 10 degrees)."""
    def corner(along, across):
        return ((np.abs(across + 7) < 6) & (along < 20)) | ((np.abs(along - 3) < 6) & (across > 0))
    assert _axis_error_deg(corner, angle_deg, 0.3) <= 2.0


@pytest.mark.parametrize("angle_deg", [0.0, 10.0, 27.0, 45.0, 63.0, 80.0])
def test_the_axis_of_a_z_door_follows_its_walls_not_their_offset(angle_deg):
    """A door whose side walls run off on opposite sides (a Z: he_e3fb5a6f's 0.70 m door): two parallel walls
    offset along their length. The line fit of their cells leaned 21 degrees across the door (a slanted lead-in,
    the robot stalled nose-in); the axis is the walls' direction."""
    def z_door(along, across):                  # 0.7 m between the walls, jambs 4 cells deep
        return ((across > 7) & (along < 2)) | ((across < -7) & (along > -2))
    assert _axis_error_deg(z_door, angle_deg, 0.25) <= 2.0
