"""Typed messages passed between stages.

Every message is a frozen dataclass with a ``stamp_s``: seconds on the injected clock (host monotonic on the robot,
simulated time in the simulator, the recorded clock in replay). Units are in field names where they could be
ambiguous (``x_m``, ``yaw_rad``, ``v_mps``). Array payloads are numpy arrays; treat them as read-only.
"""
from __future__ import annotations

import enum
from dataclasses import dataclass, field

import numpy as np

# Frame names, fixed for every stage (see README "Frames").
MAP = "map"            # ground truth; simulator and benchmark only
ODOM = "odom"          # origin at the start pose; the runtime maps here from wheel odometry
BASE_LINK = "base_link"
LIDAR = "lidar"        # configured mount pose in base_link


class Severity(enum.IntEnum):
    INFO = 0
    WARNING = 1
    ERROR = 2


@dataclass(frozen=True)
class Event:
    """Something worth telling the operator: a fault, a recovery, a dropped input. Faults are events, not
    exceptions."""
    stamp_s: float
    source: str          # e.g. "vlp16", "scout", "planner"
    kind: str            # short machine-readable tag, e.g. "stale_feedback", "bus_error", "clock_jump"
    detail: str = ""
    severity: Severity = Severity.WARNING


@dataclass(frozen=True)
class Pose2D:
    stamp_s: float
    x_m: float
    y_m: float
    yaw_rad: float
    frame: str = ODOM


@dataclass(frozen=True)
class VelocityCommand:
    """Body-frame velocity for the base (forward, counter-clockwise positive)."""
    stamp_s: float
    v_mps: float
    omega_radps: float


@dataclass(frozen=True)
class PointCloud:
    """Decoded VLP-16 points, in firing order. Arrays share one length.

    ``toh_s`` is the sensor's own seconds past the top of the hour; per-point host-clock times (the LidarClock
    estimate) travel beside the points in ``Revolution.t_host_s``.
    """
    stamp_s: float
    x_m: np.ndarray          # float32, sensor (or base_link after mount) frame
    y_m: np.ndarray
    z_m: np.ndarray
    intensity: np.ndarray    # uint8
    ring: np.ndarray         # uint8, 0 = lowest beam
    laser: np.ndarray        # uint8, firing-order id
    toh_s: np.ndarray        # float64, seconds past the top of the hour at firing
    return_kind: np.ndarray  # uint8: 1 strongest, 2 last, 3 both
    frame: str = LIDAR

    def __len__(self) -> int:
        return int(self.x_m.shape[0])


@dataclass(frozen=True)
class Revolution:
    """One sweep of the sensor, split at the configured cut angle."""
    stamp_s: float           # host time of the last point
    index: int               # revolution counter since the stream started
    start_s: float           # host time of the first point
    end_s: float             # host time of the last point
    points: PointCloud
    t_host_s: np.ndarray     # float64 per point, host clock (the de-skew/placement time)
    partial_start: bool = False   # the stream began inside this revolution
    partial_end: bool = False     # the stream ended inside this revolution


@dataclass(frozen=True)
class PlanarScan:
    """A 2-D scan for mapping: one range per azimuth bin in the ``base_link`` frame.

    ``no_return[i]`` means bin i saw nothing within the effective range: full mapping clears along it up to
    ``max_range_m``; semi mapping ignores it. Bins with neither a range nor ``no_return`` carry NaN (unknown,
    e.g. masked by the self filter).
    """
    stamp_s: float
    angles_rad: np.ndarray   # float64, bin centres, base_link, CCW from +x
    ranges_m: np.ndarray     # float64, NaN where no valid return
    no_return: np.ndarray    # bool
    max_range_m: float
    t_s: np.ndarray | None = None   # per-bin host time, for placing the scan by the pose at firing time
    frame: str = BASE_LINK


@dataclass(frozen=True)
class MotionState:
    """Base-reported velocity (Scout 0x221)."""
    stamp_s: float
    v_mps: float
    omega_radps: float


@dataclass(frozen=True)
class OdometerReading:
    """Cumulative wheel distances since power-on (Scout 0x311)."""
    stamp_s: float
    left_m: float
    right_m: float


@dataclass(frozen=True)
class BaseStatus:
    """Scout 0x211 system state. ``fault_code`` is the raw 16-bit word (byte 4 high)."""
    stamp_s: float
    vehicle_state: int       # 0 normal, 1 e-stop, 2 exception
    control_mode: int        # 0 standby, 1 CAN, 2 serial, 3 RC
    battery_voltage_v: float
    fault_code: int


@dataclass(frozen=True)
class BmsState:
    """Scout 0x361 battery management (+ the latest 0x362 words). Scales unverified on a Scout Mini."""
    stamp_s: float
    soc_pct: float
    soh_pct: float
    voltage_v: float
    current_a: float
    temperature_c: float
    alarm_word: int = 0      # 0x362 alarm status 1 (high byte) and 2
    warning_word: int = 0    # 0x362 warning status 1 (high byte) and 2


@dataclass(frozen=True)
class Goal:
    stamp_s: float
    x_m: float
    y_m: float
    source: str              # explorer name that chose it ("frontier", "dqn", "explore-lite", ...)
    info_gain: float = 0.0   # explorer's own estimate, for telemetry
    frame: str = ODOM


@dataclass(frozen=True)
class Done:
    """The explorer has finished. ``reason`` is one of DONE_REASONS."""
    stamp_s: float
    reason: str
    detail: str = ""


DONE_REASONS = ("coverage", "no_frontier", "all_blacklisted", "stuck", "budget")


@dataclass(frozen=True)
class Path:
    stamp_s: float
    xy_m: np.ndarray         # (N, 2) float64 waypoints in ``frame``
    frame: str = ODOM
    extra: dict = field(default_factory=dict)
