"""The decision loop: map -> explorer -> A* -> DWA, with the goal's life cycle kept in one place.

``Autonomy`` is a stage. The app hands it poses (odometry), scans (revolutions or planar scans) and ``now``; it
returns velocity commands. Nothing here reads a clock, opens a socket or sleeps, so the robot, the lock-step
simulator and replay drive the same object. Only the *cost* of a decision is measured with ``perf_counter``
(profiling, never control).

A goal ends in exactly one way, and the explorer is told which:
- ``reached``: the robot is within ``goal_tolerance_m``;
- ``failed``: A* found no path to it, the robot stayed boxed in through ``max_recoveries`` recoveries, or it made
  no progress along the path for ``progress_timeout_s`` (the explorer blacklists it);
- ``preempted``: the explorer itself chose another goal, or a map update put a goal that had a path into a lethal
  cell (A*'s ``GoalOccupied`` on a replan: the explorer chooses again on the new map; never a failure). A goal
  that is occupied at its first plan fails, so a goal re-chosen at the same place cannot repeat this.

Being boxed in or stalled is the robot's problem, not the goal's, so it is not a failure at first (nav2's progress
checker and recovery behaviours): after ``blocked_cycles_to_recover`` control cycles in a row with no legal DWA
trajectory, after ``stall_timeout_s`` without progress along the path nor a turn of ``stall_turn_rad`` towards it
(DWA creeping nose-first at a wall stub it cannot turn beside; a turn onto the path in place is no stall), or when A*
cannot start because the robot stands in the lethal band beyond the planner's escape radius, a recovery motion runs
(control/recovery.py: back up, arc back, creep forward or spin, whichever is clear over its own length and ends
farthest from obstacles), then the path is replanned from where the robot got to. Only when ``max_recoveries`` of
them in a row have brought no progress does the goal fail.
"""
from __future__ import annotations

import collections
import math
import time
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from .config import positive
from .control.controller import DwaController, DwaDebug
from .control.entry import APPROACH, DoorEntry, EntryConfig
from .control.local_path import nearest_on_polyline, resample
from .control.passage import Barrier, PassageConfig, check_path, disc_radius_m, passes_near
from .control.recovery import Recovery, RecoveryConfig
from .explore.base import Explorer
from .frames import wrap_angle
from .mapping.pose_buffer import PoseBuffer
from .mapping.snapshot import MapSnapshot
from .mapping.stage import MapStage, MapUpdate
from .messages import Done, Event, Goal, Path, PlanarScan, Pose2D, Revolution, Severity, VelocityCommand
from .planning.astar import AStarPlanner
from .planning.failures import GoalOccupied, PlanningFailure, StartOccupied


@dataclass(frozen=True)
class AutonomyConfig:
    """How often the loop re-decides and when a goal counts as reached or failed (TOML ``[autonomy]``)."""
    recheck_period_s: float = 1.0      # ask the explorer again this often even while a goal is active
    replan_period_s: float = 1.0       # refresh the A* path against the growing map this often
    goal_tolerance_m: float = 0.35     # a goal this close counts as reached
    progress_timeout_s: float = 25.0   # no 0.2 m of progress along the path in this long -> failed
    progress_step_m: float = 0.2
    blocked_cycles_to_recover: int = 10  # DWA with no legal trajectory this many cycles in a row -> a recovery
    max_recoveries: int = 3            # recoveries in a row without progress in between -> failed
    stall_timeout_s: float = 6.0       # no progress_step_m of progress in this long -> a recovery
    stall_turn_rad: float = 0.5        # ... nor a turn this far onto the path (DWA turning in place: no stall)
    max_decisions_per_update: int = 4  # failed goals are re-decided at once, but only this often per scan
    recovery: RecoveryConfig = field(default_factory=RecoveryConfig)
    passage: PassageConfig = field(default_factory=PassageConfig)
    entry: EntryConfig = field(default_factory=EntryConfig)

    def __post_init__(self) -> None:
        for name in ("recheck_period_s", "replan_period_s", "goal_tolerance_m", "progress_timeout_s",
                     "progress_step_m", "stall_timeout_s", "stall_turn_rad"):
            positive(name, getattr(self, name))
        for name in ("blocked_cycles_to_recover", "max_recoveries", "max_decisions_per_update"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1 (got {getattr(self, name)})")


@dataclass(frozen=True)
class Decision:
    """One explorer call that produced something (a goal or done), for the benchmark's decision times."""
    stamp_s: float
    ms: float
    result: str          # "goal" | "done"
    source: str = ""     # the goal's source ("dqn", "rescue", "frontier", ...), "" for done


class Autonomy:
    def __init__(self, map_stage: MapStage, explorer: Explorer, planner: AStarPlanner, controller: DwaController,
                 config: AutonomyConfig = AutonomyConfig()) -> None:
        self.map = map_stage
        self.explorer = explorer
        self.planner = planner
        self.controller = controller
        self.config = config
        self.poses = PoseBuffer()
        self.snapshot: MapSnapshot | None = None
        self.goal: Goal | None = None
        self.path: Path | None = None
        self.done: Done | None = None
        self.decisions: collections.deque[Decision] = collections.deque(maxlen=100_000)
        self.decisions_made = 0                  # all of them (``decisions`` keeps the latest)
        self.last_control_ok = True              # the last control cycle found a command (the safety gate counts)
        self.returning = False                   # driving back to the start (the supervisor's return)
        self.returned = False                    # ... and there (or given up: ``return_failures``)
        self.return_failures = 0
        self.return_start_m: float | None = None # odometry travelled when the return began (return_m apart)
        self.outcomes: Counter[str] = Counter()
        self.travelled_m = 0.0
        self._last_xy: tuple[float, float] | None = None
        self._last_decide_s = -math.inf
        self._last_plan_s = -math.inf
        self._progress = (math.inf, -math.inf)    # (best remaining path length, when it was reached)
        self._blocked_cycles = 0
        self.recovery = Recovery(controller.robot, controller.config, config.recovery)
        self.recoveries = 0                      # recovery motions started, over the whole run (telemetry)
        self._recoveries_in_a_row = 0
        self._stall_since = -math.inf
        self._stall_error: float | None = None   # |heading error to the path| when the stall clock last restarted
        self._events: list[Event] = []
        self.refused_gaps: list[Barrier] = []    # barriers that failed a goal (control/passage.py)
        self._barrier_seen = 0                   # replans in a row that saw one on the current goal's path
        self._goal_planned = False               # the current goal has had a path
        self._passage_radius_m = disc_radius_m(controller.robot, config.passage)
        self.entry = DoorEntry(config.entry)     # stop and turn onto a tight opening's axis (control/entry.py)
        self._entry_phase = ""
        self._turns: tuple = ()                  # the last path's turn leads, preferred by the next plan
        self._dense: tuple[Path, np.ndarray] | None = None   # (path, that path resampled) for _path_heading

    # ------------------------------------------------------------------ inputs
    def add_pose(self, pose: Pose2D) -> None:
        if self.poses.add(pose):
            xy = (pose.x_m, pose.y_m)
            if self._last_xy is not None:
                self.travelled_m += math.hypot(xy[0] - self._last_xy[0], xy[1] - self._last_xy[1])
            self._last_xy = xy

    def add_scan(self, scan: Revolution | PlanarScan, now: float) -> MapUpdate:
        update = self.map.step(scan, self.poses, now)
        if update.stats is None or update.snapshot is None:
            return update
        self.snapshot = update.snapshot
        if self.returning:
            self._replan_if_due(now)
        elif self.done is None:
            self._decide_if_due(now)
            self._replan_if_due(now)
        return update

    # ------------------------------------------------------------------ the return to the start
    def start_return(self, now: float) -> None:
        """Drive back to the start pose (the ``odom`` origin): exploration done or the battery low. The explorer
        is not asked again; its goal, if any, is preempted."""
        if self.returning:
            return
        if self.goal is not None:
            self._report("preempted")
        self.returning = True
        self.return_start_m = self.travelled_m
        self._set_goal(Goal(now, 0.0, 0.0, "return"), now)
        self._event(now, "return_started", "driving back to the start", Severity.INFO)
        self._plan(now)

    # ------------------------------------------------------------------ control
    def control(self, now: float, velocity: tuple[float, float]) -> VelocityCommand:
        zero = VelocityCommand(now, 0.0, 0.0)
        pose = self.poses.latest
        self.last_control_ok = True
        if (self.done is not None and not self.returning) or self.snapshot is None or pose is None \
                or self.goal is None:
            return zero
        if self.recovery.active is not None:
            command = self.recovery.step(self.snapshot, pose, now)
            if command is not None:
                return command
            self._plan(now)                      # the motion is over: replan from where it got to
        if self.goal is None or self.path is None:
            return zero
        command, debug = self._drive(pose, velocity, now)
        if debug.status == "goal_reached" or self._within_goal(pose):
            self._finish_goal("reached", now)
            return zero
        if debug.status == "no_legal_trajectory":
            self.last_control_ok = False
            self._blocked_cycles += 1
            if self._blocked_cycles >= self.config.blocked_cycles_to_recover:
                self._recover(now, str(debug.failure))
            return zero
        self._blocked_cycles = 0
        self._check_progress(pose, now)
        return command

    def _drive(self, pose: Pose2D, velocity: tuple[float, float], now: float):
        """The controller's cycle on the path, or the door entry's part of it (control/entry.py): the approach's
        end is not the goal's, and a turn onto the axis that is blocked gives the entry up."""
        for _ in range(3):
            step = self.entry.step(self.path, pose, now, self.snapshot)
            if step.phase != self._entry_phase:
                self._entry_phase = step.phase
                self.controller.reset()      # a new motion: the turn onto the axis is no oscillation
            if step.turn_to_yaw_rad is not None:
                command = self.controller.rotate_in_place(self.snapshot, pose, velocity, step.turn_to_yaw_rad, now)
                if command is not None:
                    self._restart_stall(now)     # the turn is the progress (no stall recovery mid-turn)
                    return command, DwaDebug(stamp_s=now, status="ok")
                self.entry.give_up()
                self._event(now, "entry_turn_blocked", "the turn onto the door's axis is not clear here: driving the "
                            "path as it is", Severity.INFO)
                continue
            command, debug = self.controller.step(self.snapshot, pose, velocity, step.path, now,
                                                  tolerance_m=step.tolerance_m)
            if not (debug.status == "goal_reached" and step.phase == APPROACH):
                break
            self.entry.arrived()
        return command, debug

    def _recover(self, now: float, why: str, give_up: str = "goal_blocked") -> None:
        """Boxed in or stalled: start a recovery motion, or fail the goal (event ``give_up``) once
        ``max_recoveries`` in a row have brought no progress."""
        self._blocked_cycles = 0
        self._restart_stall(now)
        if self._recoveries_in_a_row >= self.config.max_recoveries:
            self._event(now, give_up, f"{why}; no progress after {self._recoveries_in_a_row} recoveries")
            self._finish_goal("failed", now)
            return
        self._recoveries_in_a_row += 1
        motion = self.recovery.choose(self.snapshot, self.poses.latest, now, self._path_heading())
        if motion is None:
            self._event(now, "recovery_blocked", f"{why}; no recovery motion is clear", Severity.INFO)
            return
        self.recoveries += 1
        self.controller.reset()
        self._event(now, "recovery", f"{motion.name} ({motion.clearance_gain_m:+.2f} m clearance, "
                    f"{motion.heading_gain_rad:+.2f} rad towards the path) after: {why}", Severity.INFO)

    def _dense_path(self) -> np.ndarray:
        """The path resampled at 5 cm, once per path (replans run at 1 Hz, the stall check at 20 Hz)."""
        if self._dense is None or self._dense[0] is not self.path:
            self._dense = (self.path, resample(self.path.xy_m, 0.05))
        return self._dense[1]

    def _path_heading(self, ahead_m: float = 1.0) -> float | None:
        """The path's direction from the robot's nearest point to the one ``ahead_m`` beyond it (the heading a
        recovery should turn towards); towards the goal when there is no path."""
        pose = self.poses.latest
        if pose is None or self.goal is None:
            return None
        if self.path is None or len(self.path.xy_m) < 2:
            return math.atan2(self.goal.y_m - pose.y_m, self.goal.x_m - pose.x_m)
        dense = self._dense_path()
        i0 = int(np.argmin(np.hypot(dense[:, 0] - pose.x_m, dense[:, 1] - pose.y_m)))
        i1 = min(i0 + int(ahead_m / 0.05), len(dense) - 1)
        if i1 == i0:
            return math.atan2(self.goal.y_m - pose.y_m, self.goal.x_m - pose.x_m)
        return math.atan2(dense[i1, 1] - dense[i0, 1], dense[i1, 0] - dense[i0, 0])

    def take_events(self) -> list[Event]:
        """This loop's events, then the explorer's own (e.g. a hybrid running frontier-only without its model)."""
        out, self._events = self._events, []
        explorer_events = getattr(self.explorer, "take_events", None)
        return out + explorer_events() if explorer_events is not None else out

    # ------------------------------------------------------------------ goal life cycle
    def _decide_if_due(self, now: float) -> None:
        if self.returning:
            return
        due = self.goal is None or now - self._last_decide_s >= self.config.recheck_period_s
        for _ in range(self.config.max_decisions_per_update):
            if not due or self.done is not None:
                return
            due = self._decide(now)

    def _decide(self, now: float) -> bool:
        """Ask the explorer; returns True when it should be asked again at once (its new goal failed)."""
        self._last_decide_s = now
        t0 = time.perf_counter()
        result = self.explorer.step(self.snapshot, now, self.travelled_m)
        ms = (time.perf_counter() - t0) * 1e3
        self.decisions_made += isinstance(result, (Done, Goal))
        if isinstance(result, Done):
            self.decisions.append(Decision(now, ms, "done"))
            if self.goal is not None:
                self._report("preempted")
            self.done, self.goal, self.path = result, None, None
            self._event(now, "exploration_done", f"{result.reason}: {result.detail}", Severity.INFO)
            return False
        if result is None:
            return False
        self.decisions.append(Decision(now, ms, "goal", result.source))
        if self.goal is not None and self._same_goal(result):
            return False
        if self.goal is not None:
            self._report("preempted")
        self._set_goal(result, now)
        return not self._plan(now)

    def _set_goal(self, goal: Goal, now: float) -> None:
        self.goal = goal
        self._progress = (math.inf, now)
        self._restart_stall(now)
        self._blocked_cycles = 0
        self._recoveries_in_a_row = 0
        self._barrier_seen = 0
        self._goal_planned = False
        self.recovery.cancel()
        self.controller.reset()

    def resume(self, now: float) -> None:
        """After a pause: the time stood still is no goal's fault (progress and stall clocks restart)."""
        self._progress = (self._progress[0], now)
        self._restart_stall(now)
        self._blocked_cycles = 0

    def _replan_if_due(self, now: float) -> None:
        if self.goal is not None and now - self._last_plan_s >= self.config.replan_period_s:
            if not self._plan(now):
                self._decide_if_due(now)

    def _plan(self, now: float) -> bool:
        pose = self.poses.latest
        if pose is None or self.goal is None or self.snapshot is None:
            return False
        self._last_plan_s = now
        try:
            self.path = self.planner.plan(self.snapshot, (pose.x_m, pose.y_m), (self.goal.x_m, self.goal.y_m),
                                          prefer_turns=self._turns, start_yaw_rad=pose.yaw_rad,
                                          straight_in=self._recoveries_in_a_row == 0)
            self._turns = self.path.extra.get("turns", ())     # kept while a path uses them (planning/lead_in.py)
            self._goal_planned = True
            return not self._gap_refused(now, pose)
        except StartOccupied as exc:         # where the robot stands, not where it goes: recover, keep the goal
            self.path = None
            if self.recovery.active is None:
                self._event(now, "plan_start_blocked", str(exc))
                self._recover(now, f"StartOccupied: {exc}")
            return self.goal is not None
        except PlanningFailure as exc:
            if isinstance(exc, GoalOccupied) and self._goal_planned and not self.returning:
                # A map update moved the wall onto a goal that had a path (dm_train_img_390_s80, nearest: failing
                # it blacklisted the only frontier region left). Its region may still be open: choose again.
                self._event(now, "goal_occupied", f"GoalOccupied: {exc}", Severity.INFO)
                self._finish_goal("preempted", now)
                return False
            self._event(now, "plan_failed", f"{type(exc).__name__}: {exc}")
            self._finish_goal("failed", now)
            return False

    def _gap_refused(self, now: float, pose: Pose2D) -> bool:
        """The path just planned goes, near the robot, through a gap the padded footprint cannot pass at any
        heading (control/passage.py): after ``passage.confirmations`` replans in a row that see it (one, where the
        path runs through a gap refused before), the goal fails at once instead of stalling at the door through the
        recoveries and the progress timeout. Returns True when it failed the goal. (Not on one sighting when DWA
        is boxed in: a 0.66 m door's noisy points sometimes measure narrow once, and the robot then still passes.)"""
        cfg = self.config.passage
        if not cfg.enabled or self.path is None:
            return False
        turns = tuple((t[0], t[1]) for t in (self.path.extra or {}).get("turns", ()))    # planning/lead_in.py
        barrier = check_path(self.snapshot, self.path.xy_m, pose.x_m, pose.y_m, self._passage_radius_m, cfg,
                             self.controller.config.unknown_is_obstacle, self.config.goal_tolerance_m, turns)
        if barrier is None:
            self._barrier_seen = 0
            return False
        self._barrier_seen += 1
        known = passes_near(self.path.xy_m, self.refused_gaps, cfg.recall_m) is not None
        if self._barrier_seen < cfg.confirmations and not known:
            return False
        self._event(now, "gap_too_narrow", f"the path {barrier.along_m:.2f} m ahead, at ({barrier.x_m:.2f}, "
                    f"{barrier.y_m:.2f}), is narrower than the footprint ({2 * self._passage_radius_m:.2f} m)")
        if not known:
            self.refused_gaps.append(barrier)
        self._finish_goal("failed", now)
        return True

    def _finish_goal(self, outcome: str, now: float) -> None:
        if self.goal is None:
            return
        if self.returning:
            self._finish_return(outcome, now)
            return
        self._report(outcome)
        self.goal, self.path = None, None
        self.recovery.cancel()
        self._last_decide_s = -math.inf          # decide again on the next map update

    def _finish_return(self, outcome: str, now: float, max_failures: int = 3) -> None:
        """The home goal: reached -> returned; failed -> try again from where the robot is, ``max_failures``
        times, then stop where it is (``return_failed``)."""
        if outcome == "reached":
            self.goal, self.path, self.returned = None, None, True
            self._event(now, "returned", "back at the start", Severity.INFO)
            return
        self.return_failures += 1
        if self.return_failures >= max_failures:
            self.goal, self.path, self.returned = None, None, True
            self._event(now, "return_failed", f"gave up after {self.return_failures} failed attempts", Severity.ERROR)
            return
        self._set_goal(Goal(now, 0.0, 0.0, "return"), now)

    def _report(self, outcome: str) -> None:
        self.outcomes[outcome] += 1
        self.explorer.report(self.goal, outcome)

    def _check_progress(self, pose: Pose2D, now: float) -> None:
        remaining = self._remaining_m(pose)
        best, since = self._progress
        if remaining < best - self.config.progress_step_m:
            self._progress = (remaining, now)
            self._restart_stall(now)
            self._recoveries_in_a_row = 0
        elif now - since > self.config.progress_timeout_s:
            self._event(now, "goal_no_progress", f"{remaining:.2f} m left after {now - since:.0f} s")
            self._finish_goal("failed", now)
        elif self._turned(pose):
            # turning onto the path in place is no stall (he_616b8b90, nearest: a 3 rad turn, slow at its end,
            # took 5.5 s, and the recovery that followed backed the robot off the door). Spinning without getting
            # anywhere still fails at progress_timeout_s.
            self._restart_stall(now)
        elif now - self._stall_since > self.config.stall_timeout_s:
            self._recover(now, f"no progress for {now - self._stall_since:.0f} s ({remaining:.2f} m left)",
                          give_up="goal_stalled")

    def _turned(self, pose: Pose2D) -> bool:
        """The robot has turned ``stall_turn_rad`` onto the path since the stall clock restarted (towards it: a
        robot swinging to and fro at a jamb is stalled)."""
        error = self._heading_error(pose)
        return self._stall_error is not None and error is not None and \
            error <= self._stall_error - self.config.stall_turn_rad

    def _heading_error(self, pose: Pose2D | None) -> float | None:
        """How far the robot faces off the path's direction ahead (radians, 0..pi), None without a goal."""
        heading = self._path_heading() if pose is not None else None
        return None if heading is None else abs(wrap_angle(heading - pose.yaw_rad))

    def _restart_stall(self, now: float) -> None:
        self._stall_since, self._stall_error = now, self._heading_error(self.poses.latest)

    def _remaining_m(self, pose: Pose2D) -> float:
        """Path length still to go: from the robot's nearest point on the path to its end."""
        if self.path is None or len(self.path.xy_m) < 2:
            return 0.0 if self.goal is None else math.hypot(self.goal.x_m - pose.x_m, self.goal.y_m - pose.y_m)
        xy = np.asarray(self.path.xy_m, dtype=np.float64)
        seg = np.hypot(*np.diff(xy, axis=0).T)
        k, d, t = nearest_on_polyline(xy, pose.x_m, pose.y_m)
        return float(d + (1.0 - t) * seg[k] + seg[k + 1:].sum())

    def _goal_distance_m(self, pose: Pose2D) -> float:
        return math.hypot(self.goal.x_m - pose.x_m, self.goal.y_m - pose.y_m) if self.goal is not None else 0.0

    def _within_goal(self, pose: Pose2D) -> bool:
        return self._goal_distance_m(pose) <= self.config.goal_tolerance_m

    def _same_goal(self, goal: Goal) -> bool:
        return math.hypot(goal.x_m - self.goal.x_m, goal.y_m - self.goal.y_m) < 0.01

    def _event(self, now: float, kind: str, detail: str, severity: Severity = Severity.WARNING) -> None:
        self._events.append(Event(now, "autonomy", kind, detail, severity))
