"""Compile (or load from numba's cache) every explorer kernel before the first real decision."""
from __future__ import annotations

import time

import numpy as np

from ..mapping.layers import snapshot_from_tri
from ..mapping.snapshot import FREE, OCCUPIED, UNKNOWN, GridGeometry
from ..policy.model_meta import ModelRefused
from .base import BUILTIN, make_explorer
from .meanshift import bin_seeds, mean_shift


def warm_up() -> float:
    """Run each built-in explorer on a tiny scene (a walled room open to unknown space); returns seconds."""
    t0 = time.perf_counter()
    tri = np.full((60, 60), UNKNOWN, np.uint8)
    tri[5:55, 5:40] = FREE
    tri[5:55, 5:7] = OCCUPIED
    geometry = GridGeometry(0.05, 0.0, 0.0, 60, 60)
    snapshot = snapshot_from_tri(tri, geometry, (1.0, 1.5), 0.0)
    for name in BUILTIN:
        try:
            explorer = make_explorer(name, None, 0)
        except ModelRefused:         # dqn without its model file: nothing of it to warm (it cannot run either)
            continue
        for k in range(3):
            explorer.step(snapshot, 0.5 * k, 0.0)
    pts = np.array([[0.0, 0.0], [0.1, 0.0], [3.0, 3.0]])
    mean_shift(pts, 1.0, seeds=bin_seeds(pts, 1.0))
    return time.perf_counter() - t0
