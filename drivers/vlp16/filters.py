"""Mount transform and self filter: sensor-frame points -> ``base_link`` points with the robot's own body removed.
Both run before anything downstream (projection, mapping) sees the points."""
from __future__ import annotations

from collections import Counter

import numpy as np

from runtime.messages import BASE_LINK, PointCloud

from .config import MountConfig, SelfFilterConfig
from .revolution import slice_cloud


class MountFilter:
    """``apply(cloud)`` -> (cloud in base_link without self returns, boolean mask of the kept input points)."""

    def __init__(self, mount: MountConfig | None = None, self_filter: SelfFilterConfig | None = None) -> None:
        self.mount = mount or MountConfig()
        self.box = self_filter or SelfFilterConfig()
        self._transform = self.mount.transform()
        self.stats: Counter[str] = Counter()

    def apply(self, cloud: PointCloud) -> tuple[PointCloud, np.ndarray]:
        x, y, z = self._transform.apply(cloud.x_m, cloud.y_m, cloud.z_m)
        b = self.box
        if b.enabled:
            inside = ((x >= b.x_min_m) & (x <= b.x_max_m) & (y >= b.y_min_m) & (y <= b.y_max_m)
                      & (z >= b.z_min_m) & (z <= b.z_max_m))
            keep = ~inside
        else:
            keep = np.ones(len(cloud), dtype=bool)
        self.stats["points_in"] += len(cloud)
        self.stats["points_self_filtered"] += int(len(cloud) - keep.sum())
        moved = PointCloud(cloud.stamp_s, x, y, z, cloud.intensity, cloud.ring, cloud.laser, cloud.toh_s,
                           cloud.return_kind, frame=BASE_LINK)
        return (moved if keep.all() else slice_cloud(moved, keep)), keep
