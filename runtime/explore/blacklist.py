"""Places an explorer will not send the robot again.

``RadiusBlacklist`` (ours, nearest, rrt's ablation): a point within ``radius_m`` of any entry is excluded.
``BoxBlacklist`` (explore_lite's ``goalOnBlacklist``): excluded when |dx| and |dy| to an entry are both below the
tolerance (5 cells in the original). Neither is ever cleared, as in the originals; both are checked vectorised.
"""
from __future__ import annotations

import numpy as np


class _PointList:
    def __init__(self) -> None:
        self._xy = np.zeros((0, 2), dtype=np.float64)

    def add(self, x_m: float, y_m: float) -> None:
        self._xy = np.vstack([self._xy, [[float(x_m), float(y_m)]]])

    @property
    def points_xy_m(self) -> np.ndarray:
        return self._xy.copy()

    def __len__(self) -> int:
        return int(self._xy.shape[0])

    def contains(self, x_m: float, y_m: float) -> bool:
        return bool(self.mask(np.array([[x_m, y_m]], dtype=np.float64))[0])

    def mask(self, xy_m: np.ndarray) -> np.ndarray:
        """bool (M,): which of the (M, 2) points are excluded."""
        xy = np.asarray(xy_m, dtype=np.float64).reshape(-1, 2)
        if len(self) == 0 or xy.shape[0] == 0:
            return np.zeros(xy.shape[0], dtype=bool)
        d = np.abs(xy[:, None, :] - self._xy[None, :, :])
        return self._hit(d).any(axis=1)

    def _hit(self, d: np.ndarray) -> np.ndarray:  # d: (M, B, 2) absolute differences
        raise NotImplementedError


class RadiusBlacklist(_PointList):
    def __init__(self, radius_m: float) -> None:
        super().__init__()
        self.radius_m = float(radius_m)

    def _hit(self, d: np.ndarray) -> np.ndarray:
        return d[..., 0] ** 2 + d[..., 1] ** 2 <= self.radius_m ** 2


class BoxBlacklist(_PointList):
    def __init__(self, tolerance_m: float) -> None:
        super().__init__()
        self.tolerance_m = float(tolerance_m)

    def _hit(self, d: np.ndarray) -> np.ndarray:
        return (d[..., 0] < self.tolerance_m) & (d[..., 1] < self.tolerance_m)
