"""The last gate before CAN (``SafetyGate``) and its stop zone (TOML ``[safety.stop_zone]``); runtime/safety.py holds
the settings, the input health and the supervisor the gate reads, and re-exports everything here.

The gate zeroes the command when the supervisor does not allow motion, when an input is stale, after
``max_control_failures`` failed control cycles in a row, when raw points lie in the stop zone the command drives
into, or after shutdown; motion passes again when the cause is gone. One event per transition (hold / release),
not per cycle.

The zone is a box in ``base_link`` in front of the front bumper when the command drives forward
(``L/2 < x <= L/2 + depth``, ``|y| <= W/2``) and behind the rear bumper when it reverses; its depth grows with the
commanded speed (``depth_m + depth_per_mps_s * |v|``). Only returns between ``z_min_m`` and ``z_max_m`` above the
floor count (the floor and anything the body passes under do not). Points inside the body's own rectangle are the
robot itself and never count. Turning in place (``|v| < in_place_v_mps``) is not gated by the zone.

The zone is no wider than the body on purpose: the doors the robot must pass leave 4 cm a side, so a zone around
the sides would stop it in every door. Side contact is the controller's exact footprint test on the map.

Per revolution the points are reduced once (vectorised, well under a millisecond for the VLP-16's ~29k points) to
two sorted arrays of gaps beyond each bumper, so each check at the command rate is a binary search.
"""
from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from .config import positive
from .messages import Event, PlanarScan, PointCloud, Severity, VelocityCommand
from .robot import RobotGeometry

if TYPE_CHECKING:                      # runtime.safety imports this module
    from .safety import InputHealth, SafetyConfig, Supervisor

SOURCE = "safety"


@dataclass(frozen=True)
class StopZoneConfig:
    """The box beyond the bumper the command drives towards (TOML ``[safety.stop_zone]``)."""
    enabled: bool = True
    depth_m: float = 0.01             # zone depth beyond the bumper at standstill (a noise margin) ...
    depth_per_mps_s: float = 0.07     # ... plus this many seconds of the commanded speed, plus the braking distance
    z_min_m: float = 0.05             # returns lower than this above the floor are the floor
    z_max_m: float = 1.0              # returns higher than this are above the robot
    min_points: int = 3               # this many returns in the zone hold the robot (one is noise)
    in_place_v_mps: float = 0.02      # |v| below this is turning in place: not gated by the zone

    def __post_init__(self) -> None:
        positive("depth_m", self.depth_m)
        if self.depth_per_mps_s < 0:
            raise ValueError(f"depth_per_mps_s must be >= 0 (got {self.depth_per_mps_s})")
        if not self.z_max_m > self.z_min_m:
            raise ValueError(f"z_max_m must be > z_min_m (got {self.z_max_m} <= {self.z_min_m})")
        if self.min_points < 1:
            raise ValueError(f"min_points must be >= 1 (got {self.min_points})")
        if self.in_place_v_mps < 0:
            raise ValueError(f"in_place_v_mps must be >= 0 (got {self.in_place_v_mps})")


def cloud_points(cloud: PointCloud) -> np.ndarray:
    """A point cloud (after the mount transform, in ``base_link``) as an (N, 3) array."""
    return np.column_stack((cloud.x_m, cloud.y_m, cloud.z_m))


def scan_points(scan: PlanarScan, z_m: float) -> np.ndarray:
    """A planar scan's returns as (N, 3) ``base_link`` points at height ``z_m`` (the sensor's mount height); bins
    without a return (NaN, no_return) give no point."""
    r = np.asarray(scan.ranges_m, dtype=np.float64)
    a = np.asarray(scan.angles_rad, dtype=np.float64)
    ok = np.isfinite(r) & ~np.asarray(scan.no_return, dtype=bool)
    r, a = r[ok], a[ok]
    return np.column_stack((r * np.cos(a), r * np.sin(a), np.full(r.shape, float(z_m))))


class StopZone:
    """``update(points, now)`` once per revolution; ``check(v_mps)`` -> None or (points, nearest gap in metres)."""

    def __init__(self, config: StopZoneConfig, robot: RobotGeometry) -> None:
        self.config = config
        self.half_length_m = 0.5 * robot.length_m
        self.half_width_m = 0.5 * robot.width_m
        self.decel_mps2 = robot.max_decel_mps2
        # deepest zone any legal command can ask for: the candidates kept per revolution
        self.max_depth_m = self._depth(robot.hardware_max_v_mps)
        self.front_gap_m = np.empty(0)     # sorted distances beyond the front bumper of the candidate points
        self.rear_gap_m = np.empty(0)      # ... and beyond the rear bumper
        self.stamp_s: float | None = None  # when the points were last updated

    def _depth(self, v_mps: float) -> float:
        v = abs(v_mps)
        return self.config.depth_m + self.config.depth_per_mps_s * v + v * v / (2.0 * self.decel_mps2)

    def depth_m(self, v_mps: float) -> float:
        """Where the robot would still be moving if it braked now: the margin, the distance covered before a zero
        reaches the base (``depth_per_mps_s``: a control period plus a CAN period) and the braking distance at the
        robot's deceleration limit. Nearer points are a collision the controller did not prevent; farther ones
        are the controller's business (its footprint check on the map), so the zone never overrides a plan that
        stops in time."""
        return min(self._depth(v_mps), self.max_depth_m)

    def update(self, points: np.ndarray, now: float) -> None:
        """Keep the points that any zone could contain, as gaps beyond each bumper (sorted)."""
        p = np.asarray(points)
        if p.ndim != 2 or p.shape[1] != 3:
            raise ValueError(f"points must be an (N, 3) array (got shape {p.shape})")
        x, y, z = p[:, 0], p[:, 1], p[:, 2]
        c, a = self.config, self.half_length_m
        # comparisons with NaN are False: non-finite points drop out here
        band = (z >= c.z_min_m) & (z <= c.z_max_m) & (np.abs(y) <= self.half_width_m)
        ax = np.abs(x)
        band &= (ax > a) & (ax <= a + self.max_depth_m)
        xs = x[band]
        self.front_gap_m = np.sort(xs[xs > 0] - a)
        self.rear_gap_m = np.sort(-xs[xs < 0] - a)
        self.stamp_s = float(now)

    def check(self, v_mps: float) -> tuple[int, float] | None:
        """(points in the zone, the nearest one's distance beyond the bumper) when at least ``min_points`` lie in
        the zone the command ``v_mps`` drives into; None when clear or when turning in place."""
        if abs(v_mps) < self.config.in_place_v_mps:
            return None
        gaps = self.front_gap_m if v_mps > 0 else self.rear_gap_m
        n = int(np.searchsorted(gaps, self.depth_m(v_mps), side="right"))
        if n < self.config.min_points:
            return None
        return n, float(gaps[0])


class SafetyGate:
    """The last check before CAN. Feed it the points (``update_points``) and each control cycle's outcome
    (``note_control``); ask it per command (``filter`` or ``check``).

    ``hold_reason`` is pure; ``check`` and ``filter`` also record held <-> passing transitions as events. Call one
    of them once per command, with the command about to be sent (the stop zone depends on its direction)."""

    def __init__(self, config: SafetyConfig, robot: RobotGeometry = RobotGeometry()) -> None:
        self.config = config
        self.robot = robot
        self.zone = StopZone(config.stop_zone, robot)
        self.control_failures = 0            # failed control cycles in a row
        self.shutdown_s: float | None = None
        self.held_reason: str | None = None  # the reason of the last check (None: passing)
        self.held_since_s: float | None = None
        self._hold_cause = ""                # the reason the current hold began with
        self.holds: Counter[str] = Counter()  # transitions to held, by cause (telemetry)
        self._events: list[Event] = []

    # ------------------------------------------------------------------ inputs
    def update_points(self, points_xyz: np.ndarray, now: float) -> None:
        """A revolution's points in ``base_link`` (N, 3), after the mount transform. Feed them before the lidar's
        self filter (or with its box no larger than the body): a box beyond the bumpers hides the zone."""
        self.zone.update(points_xyz, now)

    def update_scan(self, scan: PlanarScan, z_m: float, now: float) -> None:
        """A planar scan, its returns taken at height ``z_m`` (the sensor's mount height)."""
        self.zone.update(scan_points(scan, z_m), now)

    def note_control(self, ok: bool) -> None:
        """One control cycle's outcome: a planner/DWA failure counts, a success resets the count."""
        self.control_failures = 0 if ok else self.control_failures + 1

    def shutdown(self, now: float) -> None:
        """Zero from now on."""
        if self.shutdown_s is None:
            self.shutdown_s = now

    # ------------------------------------------------------------------ decisions
    def hold_reason(self, now: float, health: InputHealth, supervisor: Supervisor, v_mps: float) -> str | None:
        """None when a command of forward speed ``v_mps`` may pass now; otherwise a short reason."""
        cause = self._cause(now, health, supervisor, v_mps)
        return None if cause is None else cause[1]

    def check(self, now: float, health: InputHealth, supervisor: Supervisor, v_mps: float) -> str | None:
        """``hold_reason``, recording a hold / release event when the decision changes."""
        cause = self._cause(now, health, supervisor, v_mps)
        reason = None if cause is None else cause[1]
        if reason is not None and self.held_reason is None:
            self.holds[cause[0]] += 1
            self.held_since_s, self._hold_cause = now, reason
            self._emit(now, "hold", reason, Severity.WARNING)
        elif reason is None and self.held_reason is not None:
            held_s = now - self.held_since_s
            self._emit(now, "release", f"after {held_s:.2f} s ({self._hold_cause})", Severity.INFO)
            self.held_since_s = None
        self.held_reason = reason
        return reason

    def filter(self, cmd: VelocityCommand, now: float, health: InputHealth, supervisor: Supervisor) -> VelocityCommand:
        """``cmd`` when it may pass, else zero (stamped ``now``). A hold should reach the base as an explicit stop
        (the driver's ``stop``), not through its deceleration ramp."""
        if self.check(now, health, supervisor, cmd.v_mps) is None:
            return cmd
        return VelocityCommand(now, 0.0, 0.0)

    @property
    def held(self) -> bool:
        return self.held_reason is not None

    def take_events(self) -> list[Event]:
        out, self._events = self._events, []
        return out

    # ------------------------------------------------------------------ internals
    def _cause(self, now: float, health: InputHealth, supervisor: Supervisor, v_mps: float) -> tuple[str, str] | None:
        """(cause, reason) of a hold, first match wins; None when the command may pass."""
        if self.shutdown_s is not None:
            return "shutdown", "shutdown"
        if not supervisor.motion_allowed:
            return "supervisor", f"supervisor {supervisor.state.value}"
        for name in health.stale(now):
            label = health.label(name)
            age = health.age_s(name, now)
            return name, f"{label} never seen" if math.isinf(age) else f"{label} stale {age:.2f} s"
        if self.control_failures >= self.config.max_control_failures:
            return "control", f"{self.control_failures} control failures in a row"
        if not math.isfinite(v_mps):
            return "command", f"non-finite command v = {v_mps}"
        return self._zone_cause(now, v_mps)

    def _zone_cause(self, now: float, v_mps: float) -> tuple[str, str] | None:
        zone = self.zone
        if not self.config.stop_zone.enabled or abs(v_mps) < self.config.stop_zone.in_place_v_mps:
            return None
        if zone.stamp_s is None:
            return "stop_zone", "stop zone: no points yet"
        age = now - zone.stamp_s
        if age > self.config.lidar_stale_s:
            return "stop_zone", f"stop zone: points {age:.2f} s old"
        hit = zone.check(v_mps)
        if hit is None:
            return None
        n, gap = hit
        side = "ahead" if v_mps > 0 else "behind"
        return "stop_zone", f"stop zone: {n} points {gap:.2f} m {side}"

    def _emit(self, now: float, kind: str, detail: str, severity: Severity) -> None:
        self._events.append(Event(now, SOURCE, kind, detail, severity))
