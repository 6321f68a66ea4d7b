"""Door entry: stop on a tight opening's axis, turn onto it in place, then drive in straight.

Why: a 0.58 m robot in a 0.66 m door has 4 cm a side, so it must enter within about 7 degrees of the opening's
axis. The planner's lead-in (planning/lead_in.py) puts a path vertex on the axis half a metre before the
opening, but DWA tracking that path cuts the corner: off a 1.0 m corridor it began its 90-degree turn 0.4 m
before the door's axis, arrived 5 cm off it and 25 degrees askew, nose-in between the jambs, and no recovery
could fix the angle there. nav2 has the same problem at a waypoint and answers it with a goal heading; this does
the same at each entry point the planner names (``Path.extra["entries"]``: x, y and the axis heading into the
opening):

1. approach: the controller is given the path only up to the entry point, with a tight goal tolerance
   (``reach_m``), so it slows and stops on the axis instead of cutting the corner (or, stuck within ``settle_m``
   of the point for ``settle_s``, where it is: a non-holonomic robot beside the point may never reach it);
2. align: it turns in place (``DwaController.rotate_in_place``, where the circumscribed circle is clear) until
   it faces the axis within ``align_rad``;
3. then the path as usual. An entry is finished once aligned, once the robot is past its point along the axis,
   once the robot has left it without turning (it may not rotate there), or after ``max_s``; a later path's
   entry near a finished one stays finished, so a replan does not stop the robot twice at one door.

The state outlives goals (the explorer re-chooses its goal about every second); finished entries are
remembered for ``memory_s`` while the robot stays within ``forget_m`` of them. Nothing here reads a clock
(``now`` is handed in).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..config import positive
from ..frames import wrap_angle
from ..mapping.snapshot import MapSnapshot
from ..messages import Path, Pose2D
from .footprint import ObstacleWindow
from .local_path import nearest_on_polyline

APPROACH, ALIGN = "approach", "align"


@dataclass(frozen=True)
class EntryConfig:
    """TOML ``[autonomy.entry]``: the door entry (stop on a tight opening's axis, turn, drive in)."""
    enabled: bool = True
    reach_m: float = 0.025         # the approach ends this close to the entry point (5 cm: the robot stalled
                                   # nose-in 4.4 cm off a 0.66 m door's middle)
    align_rad: float = 0.05        # ... and the turn once the robot faces the axis this closely
    settle_m: float = 0.10         # ... or once it is this close and stuck: it moved less than
    settle_move_m: float = 0.02    # this and turned less than
    settle_turn_rad: float = 0.2   # this in
    settle_s: float = 2.0          # this long. A non-holonomic robot a few cm beside or past the point may not
                                   # reach it (side door 0.76 m: it crept 1 cm a second 6 cm short, 4 recoveries);
                                   # one turning in place to back onto it is not stuck
    on_path_m: float = 0.10        # an entry counts only this close to the path (the planner's are on it)
    ahead_m: float = 1.5           # ... and only this close to the robot (farther, the map may still change)
    same_m: float = 0.25           # a later path's entry this close to a finished one is the same door
    leave_m: float = 0.15          # aligning, a robot this far from the point drove on instead: finished
    lane_m: float = 0.25           # beyond the point along the axis and this close to it: past the entry ...
    pass_rad: float = 0.15         # ... when facing along the axis this closely ...
    past_m: float = 0.30           # ... or when this far beyond, at any heading
    max_s: float = 12.0            # an entry not finished in this long is given up (the usual path follows)
    turn_reach_m: float = 0.10     # a turn lead's point (beside the axis, planning/lead_in.py) counts as reached
                                   # this close, and is not centred: the robot turns anywhere near it, and at 2.5 cm
                                   # it circled the point for 10 s
    memory_s: float = 60.0         # a finished entry is not stopped at again for this long ...
    forget_m: float = 1.0          # ... while the robot stays this close to it: back from elsewhere, it stops
                                   # again (he_76ef973a: through a 0.70 m door, out again, back 25 s later
                                   # without the stop, 37 degrees askew in the door's mouth, the goal failed)
    near_m: float = 0.2            # the opening's sides: the obstacles this far beyond the point along the axis ...
    far_m: float = 1.0             # ... up to this far ...
    half_width_m: float = 0.6      # ... and this close to it (``centre_on_opening``)
    side_points: int = 3           # the k-th nearest on each side is its face

    def __post_init__(self) -> None:
        for name in ("reach_m", "turn_reach_m", "align_rad", "settle_m", "settle_move_m", "settle_turn_rad",
                     "settle_s", "on_path_m", "ahead_m", "same_m", "leave_m", "lane_m", "pass_rad", "past_m",
                     "max_s", "memory_s", "forget_m", "near_m", "far_m", "half_width_m"):
            positive(name, getattr(self, name))
        if self.side_points < 1 or self.far_m <= self.near_m:
            raise ValueError("side_points must be >= 1 and far_m > near_m")


@dataclass(frozen=True)
class EntryStep:
    """What the controller is given this cycle: the path and its goal tolerance, or a heading to turn onto."""
    path: Path
    tolerance_m: float | None = None     # approach: the entry point counts as reached this close
    turn_to_yaw_rad: float | None = None # align: turn in place onto this heading instead of driving
    phase: str = ""


class DoorEntry:
    def __init__(self, config: EntryConfig = EntryConfig()) -> None:
        self.config = config
        self.entries_done = 0                    # over the whole run (telemetry, tests)
        self.reset()

    def reset(self) -> None:
        """Forget every entry (a new run). Not on a new goal: the explorer re-chooses its goal about every second,
        and a robot turning onto a door's axis for one goal goes on turning for the next one through that door."""
        self._finished: list[tuple[float, float, float, float]] = []      # x, y, yaw, when
        self._active: tuple[float, float, float] | None = None
        self._phase = APPROACH
        self._since = 0.0
        self._settle: Pose2D | None = None        # within settle_m: where (and when) the robot last moved
        self._now = 0.0
        self._cache: tuple | None = None

    def step(self, path: Path, pose: Pose2D, now: float, snapshot: MapSnapshot | None = None) -> EntryStep:
        """The controller's input for this cycle (the path unchanged when no entry applies). With ``snapshot``,
        a new entry point is centred between the opening's jambs in the returns (``centre_on_opening``)."""
        if not self.config.enabled:
            return EntryStep(path)
        self._now = now
        self._finished = [f for f in self._finished if now - f[3] <= self.config.memory_s
                          and math.hypot(f[0] - pose.x_m, f[1] - pose.y_m) <= self.config.forget_m]
        before = self._active
        entry = self._current(path, pose, now)
        turn = entry is not None and _is_turn_point(path, entry)
        if entry is not None and entry is not before and snapshot is not None and not turn:
            entry = self._active = centre_on_opening(snapshot, entry, self.config)
        if entry is None:
            return EntryStep(path)
        x, y, yaw = entry
        c = self.config
        reach = c.turn_reach_m if turn else c.reach_m
        if self._phase == APPROACH and self._arrived(pose, math.hypot(pose.x_m - x, pose.y_m - y), now, reach):
            self._phase = ALIGN
        if self._phase == ALIGN:
            if turn:
                yaw = _toward_merge(path, entry, pose, yaw)
            if abs(wrap_angle(pose.yaw_rad - yaw)) <= c.align_rad or \
                    math.hypot(pose.x_m - x, pose.y_m - y) > c.leave_m:
                self._finish()
                return EntryStep(path)
            return EntryStep(path, turn_to_yaw_rad=yaw, phase=ALIGN)
        return EntryStep(self._cut(path, APPROACH), tolerance_m=reach, phase=APPROACH)

    def _arrived(self, pose: Pose2D, distance_m: float, now: float, reach_m: float) -> bool:
        """Within ``reach_m`` of the point, or within ``settle_m`` of it and stuck for ``settle_s``."""
        c, ref = self.config, self._settle
        if distance_m <= reach_m:
            return True
        if distance_m > c.settle_m:
            self._settle = None
            return False
        if ref is None or math.hypot(pose.x_m - ref.x_m, pose.y_m - ref.y_m) > c.settle_move_m or \
                abs(wrap_angle(pose.yaw_rad - ref.yaw_rad)) > c.settle_turn_rad:
            self._settle = Pose2D(now, pose.x_m, pose.y_m, pose.yaw_rad)
            return False
        return now - ref.stamp_s >= c.settle_s

    def _cut(self, path: Path, phase: str) -> Path:
        """The path up to the entry point, kept while the path and the entry are the same (the controller
        resamples a path only when it is a new object)."""
        key = (id(path), phase, self._active)
        if self._cache is None or self._cache[0] != key or self._cache[1] is not path:
            x, y, _ = self._active
            self._cache = (key, path, _until(path, x, y))
        return self._cache[2]

    def give_up(self) -> None:
        """The turn is blocked here (no legal rotation in place): finish the entry, drive the path as usual."""
        self._finish()

    def arrived(self) -> None:
        """The controller reached the approach's end (within ``reach_m``): turn next."""
        if self._active is not None:
            self._phase = ALIGN

    def _finish(self) -> None:
        if self._active is not None:
            self._finished.append((*self._active, self._now))
            self.entries_done += 1
        self._active = None
        self._phase = APPROACH

    def _current(self, path: Path, pose: Pose2D, now: float) -> tuple[float, float, float] | None:
        """The entry this cycle works on: the active one while the path still names it, else the first ahead."""
        c = self.config
        entries = [e for e in path.extra.get("entries", ()) if not self._is_finished(e)]
        if self._active is not None:
            same = [e for e in entries if math.hypot(e[0] - self._active[0], e[1] - self._active[1]) < c.same_m]
            if not same and _distance_to(path, self._active) <= c.on_path_m:
                same = [self._active]           # the new path runs through it still, though it names another
            if not same:
                self._active, self._phase = None, APPROACH     # the path goes elsewhere now: not done, forgotten
            elif now - self._since <= c.max_s and not self._passed(self._active, pose, path):
                return self._active             # where it was first named: a replan's moves a cell or two
                                                # (the lead length ties), and a moving target is never reached
            else:
                self._finish()
        for e in entries:
            if self._is_finished(e) or self._passed(e, pose, path):
                continue
            if math.hypot(e[0] - pose.x_m, e[1] - pose.y_m) > c.ahead_m or _distance_to(path, e) > c.on_path_m:
                continue
            self._active, self._phase, self._since = e, APPROACH, now
            self._settle = None
            return e
        return None

    def _is_finished(self, e) -> bool:
        """Finished within ``memory_s``, here, in this direction (back out through the door is another entry)."""
        c = self.config
        return any(math.hypot(e[0] - x, e[1] - y) < c.same_m and abs(wrap_angle(e[2] - yaw)) < 0.5
                   for x, y, yaw, _ in self._finished)

    def _passed(self, e, pose: Pose2D, path: Path) -> bool:
        """The robot is in the door's lane (within ``lane_m`` of the axis line) beyond the entry point along the
        axis: by more than ``reach_m`` facing along it (within ``pass_rad``), or by more than ``past_m`` at any
        heading. Not a robot beside the door in the corridor (a door a few degrees off the corridor's normal put
        such a robot 5 cm "beyond" along its axis), nor one a few centimetres past the point facing askew (the
        point moves a cell or two as the map fills in): that one backs onto the point and turns there. Nor one
        whose path runs back to the point first (more than ``past_m`` of it before the point): a turn lead's point
        beside the axis of a door along a wall (planning/lead_in.py), which the robot, already near the door,
        backs off to."""
        x, y, yaw = e
        c = self.config
        if _ahead_on_path(path, e, pose) > c.past_m:
            return False
        dx, dy = pose.x_m - x, pose.y_m - y
        along = dx * math.cos(yaw) + dy * math.sin(yaw)
        across = -dx * math.sin(yaw) + dy * math.cos(yaw)
        if abs(across) > c.lane_m or along <= c.reach_m:
            return False
        return along > c.past_m or abs(wrap_angle(pose.yaw_rad - yaw)) <= c.pass_rad


def centre_on_opening(snapshot: MapSnapshot, entry: tuple[float, float, float],
                      config: EntryConfig = EntryConfig()) -> tuple[float, float, float]:
    """The entry point moved across the axis to midway between the opening's sides, as the controller's obstacle
    model (the returns themselves, control/footprint.py) has them: the obstacles from ``near_m`` to ``far_m``
    beyond the point along the axis and within ``half_width_m`` of it, split by side, the ``k``-th nearest to the
    axis on each (a noisy return or two is not the jamb). Why: the planner's point lies on an axis through a
    5 cm cell's centre, up to 2.5 cm off the door's middle, and a 0.66 m door leaves 4 cm a side; 4.4 cm off, the
    robot stalled nose-in at 45 degrees. Unchanged where either side has fewer than ``k`` obstacles or the gap is
    no opening (wider than ``2 * half_width_m``)."""
    x, y, yaw = entry
    c = config
    window = ObstacleWindow.around(snapshot, x, y, c.far_m + c.half_width_m)
    ox, oy = _obstacle_xy(window)
    ca, sa = math.cos(yaw), math.sin(yaw)
    along = (ox - x) * ca + (oy - y) * sa
    across = -(ox - x) * sa + (oy - y) * ca
    band = (along >= c.near_m) & (along <= c.far_m) & (np.abs(across) <= c.half_width_m)
    left, right = np.sort(across[band & (across > 0)]), np.sort(-across[band & (across <= 0)])
    k = c.side_points
    if len(left) < k or len(right) < k:
        return entry
    shift = 0.5 * (left[k - 1] - right[k - 1])
    return (x - sa * shift, y + ca * shift, yaw)


def _obstacle_xy(window: ObstacleWindow) -> tuple[np.ndarray, np.ndarray]:
    """Every obstacle of the window as points: a cell's returns where it has them, else its centre."""
    res = window.resolution_m
    starts = window.point_start
    iy, ix = np.nonzero(window.occ)
    w = window.occ.shape[1]
    cells = iy * w + ix
    bare = starts[cells + 1] == starts[cells]
    px = np.concatenate((window.origin_x_m + window.point_uv[:, 0] * res,
                         window.origin_x_m + (ix[bare] + 0.5) * res))
    py = np.concatenate((window.origin_y_m + window.point_uv[:, 1] * res,
                         window.origin_y_m + (iy[bare] + 0.5) * res))
    return px, py


def _distance_to(path: Path, e) -> float:
    xy = np.asarray(path.xy_m, dtype=np.float64)
    if len(xy) < 2:
        return math.inf
    _, d, _ = nearest_on_polyline(xy, e[0], e[1])
    return d


def _is_turn_point(path: Path, e) -> bool:
    """Whether the entry is one of the path's turn leads' points (``Path.extra["turns"]``)."""
    return any(math.hypot(t[0] - e[0], t[1] - e[1]) < 0.02 for t in (path.extra or {}).get("turns", ()))


def _toward_merge(path: Path, e, pose: Pose2D, yaw: float) -> float:
    """The heading from the robot onto a turn lead's merge point (``Path.extra["turns"]``: turn x, y, merge x, y).
    Why not the turn's own heading: the robot turns anywhere within ``turn_reach_m`` of the point, and 10 cm beside
    it the planned 10 degrees would meet the axis at the door's face, not 0.5 m before it (corner door 0.70 m,
    2.5 cm: it arrived 6 cm off the axis and stalled through 5 recoveries)."""
    for tx, ty, mx, my in (path.extra or {}).get("turns", ()):
        if math.hypot(tx - e[0], ty - e[1]) < 0.02 and math.hypot(mx - pose.x_m, my - pose.y_m) > 0.2:
            return math.atan2(my - pose.y_m, mx - pose.x_m)
    return yaw


def _ahead_on_path(path: Path, e, pose: Pose2D) -> float:
    """How far along the path the point nearest ``e`` lies beyond the point nearest the robot (metres)."""
    xy = np.asarray(path.xy_m, dtype=np.float64)
    if len(xy) < 2:
        return 0.0
    cum = np.concatenate(([0.0], np.cumsum(np.hypot(*np.diff(xy, axis=0).T))))

    def at(x: float, y: float) -> float:
        k, _, t = nearest_on_polyline(xy, x, y)
        return float(cum[k] + t * (cum[k + 1] - cum[k]))
    return at(e[0], e[1]) - at(pose.x_m, pose.y_m)


def _until(path: Path, x: float, y: float) -> Path:
    """The path up to the entry point (which becomes its end)."""
    xy = np.asarray(path.xy_m, dtype=np.float64)
    k, _, _ = nearest_on_polyline(xy, x, y)
    head = xy[:k + 1]
    if math.hypot(head[-1, 0] - x, head[-1, 1] - y) < 1e-6:
        head = head[:-1]
    out = np.vstack((head, [[x, y]]))
    return Path(stamp_s=path.stamp_s, xy_m=out, frame=path.frame, extra=path.extra)
