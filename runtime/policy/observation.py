"""The one observation builder: the robot's local map as the DQN sees it (the runtime and the training env both
import this module, so the robot and the environment can never build different inputs).

A window of ``window_m`` metres around the robot, heading-up (the robot's forward axis points to the top row, its
left to the left column), sampled from the snapshot's tri-state grid at the grid's own resolution (nearest cell,
so the codes stay exact; cells outside the grid are unknown), encoded free 255 / unknown 127 / occupied 0, then
``cv2.INTER_AREA``-resized to ``size`` x ``size`` uint8. After the resize, every pixel whose centre lies within
``robot_radius_m`` of the window's centre is set to ``robot_value`` (80): the robot's own mark is exact, not
blurred by the resize (the paper's "gray value 80 within a 0.3 m radius").

The window is ``n_src = round(window_m / resolution)`` cells wide, rounded to a multiple of ``size`` so the area
resize is an exact integer reduction (12.6 m at 5 cm: 252 cells, 3 cells per pixel). The robot's cell centre is
the window centre. Work per call: one 252 x 252 ``warpAffine`` (nearest), one lookup, one resize.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import cv2
import numpy as np

from ..mapping.snapshot import FREE, OCCUPIED, UNKNOWN, GridGeometry, MapSnapshot

ENCODING = {"free": 255, "unknown": 127, "occupied": 0}
ENCODING_NAME = "free255_unknown127_occupied0"


@dataclass(frozen=True)
class ObservationSpec:
    """What the model was trained on; written into the model's metadata and checked against it on load."""
    window_m: float = 12.6        # side of the local window (about 3x the 4 m effective range)
    size: int = 84                # output pixels per side (the paper's 84 x 84)
    robot_value: int = 80         # gray value of the robot's mark
    robot_radius_m: float = 0.3   # radius of the mark
    encoding: str = ENCODING_NAME
    heading_up: bool = True
    interpolation: str = "INTER_AREA"

    def __post_init__(self) -> None:
        if not self.window_m > 0 or self.size < 8:
            raise ValueError("window_m must be > 0 and size >= 8")
        if not 0 <= self.robot_value <= 255 or self.robot_radius_m < 0:
            raise ValueError("robot_value must be 0..255 and robot_radius_m >= 0")

    def to_dict(self) -> dict:
        return asdict(self)

    @property
    def metres_per_pixel(self) -> float:
        return self.window_m / self.size


def _lut() -> np.ndarray:
    lut = np.full(256, ENCODING["unknown"], np.uint8)
    lut[FREE] = ENCODING["free"]
    lut[OCCUPIED] = ENCODING["occupied"]
    lut[UNKNOWN] = ENCODING["unknown"]
    return lut


class ObservationBuilder:
    """``build(tri, geometry, x_m, y_m, yaw_rad) -> uint8 (size, size)``; ``from_snapshot(snapshot)``."""

    def __init__(self, spec: ObservationSpec | None = None) -> None:
        self.spec = spec or ObservationSpec()
        self._lut = _lut()
        self._mark = self._robot_mark()
        self._n_src: dict[float, int] = {}

    def n_src(self, resolution_m: float) -> int:
        """Window side in grid cells: a multiple of ``size`` (at least one cell per pixel)."""
        n = self._n_src.get(resolution_m)
        if n is None:
            size = self.spec.size
            n = max(1, int(round(self.spec.window_m / resolution_m / size))) * size
            self._n_src[resolution_m] = n
        return n

    def from_snapshot(self, snapshot: MapSnapshot) -> np.ndarray:
        x, y = snapshot.robot_xy_m
        return self.build(snapshot.tri, snapshot.geometry, x, y, snapshot.robot_yaw_rad)

    def build(self, tri: np.ndarray, geometry: GridGeometry, x_m: float, y_m: float, yaw_rad: float) -> np.ndarray:
        n = self.n_src(geometry.resolution_m)
        crop = cv2.warpAffine(np.ascontiguousarray(tri, np.uint8), self.source_matrix(geometry, x_m, y_m, yaw_rad, n),
                              (n, n), flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP,
                              borderMode=cv2.BORDER_CONSTANT, borderValue=UNKNOWN)
        coded = cv2.LUT(crop, self._lut)
        size = self.spec.size
        img = coded if n == size else cv2.resize(coded, (size, size), interpolation=cv2.INTER_AREA)
        img[self._mark] = self.spec.robot_value
        return img

    @staticmethod
    def source_matrix(geometry: GridGeometry, x_m: float, y_m: float, yaw_rad: float, n: int) -> np.ndarray:
        """2x3 matrix from a window pixel (col c, row r) to the grid's (ix, iy) pixel coordinates.

        Window pixel (c, r) is the point ``forward = (cy - r) * res``, ``left = (cx - c) * res`` in the robot's
        frame (cx = cy = (n - 1) / 2), i.e. ``x = x_m + cos(yaw) forward - sin(yaw) left`` and
        ``y = y_m + sin(yaw) forward + cos(yaw) left``; grid pixel ``ix = (x - origin_x) / res - 0.5`` (OpenCV
        samples at pixel centres), the same for y. The robot's own cell centre lands on the window centre."""
        res = geometry.resolution_m
        iy0, ix0 = geometry.cell_of(x_m, y_m)            # centre on the robot's cell: exact, no half-cell jitter
        c, s = math.cos(yaw_rad), math.sin(yaw_rad)
        half = (n - 1) / 2.0
        # forward = half - r, left = half - col (cells):  ix = ix0 + c*forward - s*left,  iy = iy0 + s*forward + c*left
        return np.array([[s, -c, ix0 + (c - s) * half],
                         [-c, -s, iy0 + (s + c) * half]], dtype=np.float64)

    def _robot_mark(self) -> np.ndarray:
        size, mpp = self.spec.size, self.spec.metres_per_pixel
        centre = (size - 1) / 2.0
        r = (np.arange(size) - centre) * mpp
        return (r[:, None] ** 2 + r[None, :] ** 2) <= self.spec.robot_radius_m ** 2 + 1e-12
