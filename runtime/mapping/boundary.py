"""The optional exploration boundary as a cell mask (``MapSnapshot.boundary``).

A polygon (odom metres) is filled with ``cv2.fillPoly`` (sub-cell vertex precision, a cell is inside when its
centre is); a radius boundary is the disc of cells whose centres lie within ``radius_m`` of the odom origin (the
start pose). Without a boundary explorers cannot end on coverage, only on frontiers running out.
"""
from __future__ import annotations

import cv2
import numpy as np

from .config import BoundaryConfig
from .snapshot import GridGeometry

_SHIFT = 8    # fixed-point bits for fillPoly vertices


def boundary_mask(config: BoundaryConfig, geometry: GridGeometry) -> np.ndarray | None:
    """bool (height, width) mask of cells inside the boundary, or None when no boundary is configured."""
    if not config.enabled:
        return None
    g = geometry
    if config.polygon_xy_m:
        pts = np.asarray(config.polygon_xy_m, dtype=np.float64)
        # cell (iy, ix) has its centre at integer (ix, iy) in these coordinates, as fillPoly expects
        col = (pts[:, 0] - g.origin_x_m) / g.resolution_m - 0.5
        row = (pts[:, 1] - g.origin_y_m) / g.resolution_m - 0.5
        fixed = np.round(np.stack([col, row], axis=1) * (1 << _SHIFT)).astype(np.int32)
        mask = np.zeros((g.height, g.width), dtype=np.uint8)
        cv2.fillPoly(mask, [fixed], 1, lineType=cv2.LINE_8, shift=_SHIFT)
        return mask.astype(bool)
    xs = g.origin_x_m + (np.arange(g.width) + 0.5) * g.resolution_m
    ys = g.origin_y_m + (np.arange(g.height) + 0.5) * g.resolution_m
    return (ys[:, None] ** 2 + xs[None, :] ** 2) <= config.radius_m ** 2
