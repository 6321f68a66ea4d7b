"""Frames and rigid transforms.

``map`` (ground truth, simulation/benchmark only) -> ``odom`` (origin at the start pose; the runtime maps here)
-> ``base_link`` (robot centre on the floor, x forward, y left, z up) -> ``lidar`` (configured mount pose).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .messages import BASE_LINK, LIDAR, MAP, ODOM  # noqa: F401  (re-exported frame names)


def wrap_angle(a_rad: float) -> float:
    """Wrap to [-pi, pi)."""
    return (a_rad + math.pi) % (2.0 * math.pi) - math.pi


@dataclass(frozen=True)
class Transform2D:
    """Planar pose of a child frame in a parent frame: p_parent = R(yaw) p_child + t."""
    x_m: float = 0.0
    y_m: float = 0.0
    yaw_rad: float = 0.0

    def compose(self, child: "Transform2D") -> "Transform2D":
        """self ∘ child: the child's pose expressed in self's parent frame."""
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        return Transform2D(self.x_m + c * child.x_m - s * child.y_m,
                           self.y_m + s * child.x_m + c * child.y_m,
                           wrap_angle(self.yaw_rad + child.yaw_rad))

    def inverse(self) -> "Transform2D":
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        return Transform2D(-(c * self.x_m + s * self.y_m), s * self.x_m - c * self.y_m, wrap_angle(-self.yaw_rad))

    def apply(self, xy: np.ndarray) -> np.ndarray:
        """Transform (N, 2) child-frame points into the parent frame."""
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        xy = np.asarray(xy, dtype=np.float64)
        out = np.empty_like(xy)
        out[:, 0] = c * xy[:, 0] - s * xy[:, 1] + self.x_m
        out[:, 1] = s * xy[:, 0] + c * xy[:, 1] + self.y_m
        return out


@dataclass(frozen=True)
class Transform3D:
    """Pose of a child frame in a parent frame from translation and roll/pitch/yaw (Z-Y-X, as ROS)."""
    x_m: float = 0.0
    y_m: float = 0.0
    z_m: float = 0.0
    roll_rad: float = 0.0
    pitch_rad: float = 0.0
    yaw_rad: float = 0.0

    def rotation(self) -> np.ndarray:
        cr, sr = math.cos(self.roll_rad), math.sin(self.roll_rad)
        cp, sp = math.cos(self.pitch_rad), math.sin(self.pitch_rad)
        cy, sy = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        return np.array([
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ])

    def apply(self, x: np.ndarray, y: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Transform child-frame coordinates (same-length arrays) into the parent frame (float32 out)."""
        r = self.rotation().astype(np.float32)
        xo = r[0, 0] * x + r[0, 1] * y + r[0, 2] * z + np.float32(self.x_m)
        yo = r[1, 0] * x + r[1, 1] * y + r[1, 2] * z + np.float32(self.y_m)
        zo = r[2, 0] * x + r[2, 1] * y + r[2, 2] * z + np.float32(self.z_m)
        return xo.astype(np.float32), yo.astype(np.float32), zo.astype(np.float32)
