"""Start-up warm-up: compile (or load from numba's cache) every kernel and touch every lazy import before the
first real input, so no decision, plan or control cycle pays for a JIT compile on the robot."""
from __future__ import annotations

import time

import numpy as np

from .control import warm_up as warm_up_control
from .control.controller import DwaController
from .explore.base import make_explorer
from .mapping.warm import warm_up as warm_up_mapping
from .mapping.layers import snapshot_from_tri
from .mapping.snapshot import FREE, UNKNOWN, GridGeometry
from .messages import Pose2D
from .planning.astar import AStarPlanner
from .planning.astar import warm_up as warm_up_planning
from .policy.validity import warm_up as warm_up_validity


def warm_up(explorer: str, settings) -> float:
    """Run each stage once on a tiny synthetic scene; returns the seconds it took. ``explorer`` is warmed on a
    throwaway instance, so the real one starts with a clean memory."""
    t0 = time.perf_counter()
    warm_up_mapping()
    warm_up_planning()
    warm_up_control()
    warm_up_validity()                             # the learned explorers' information-gain kernel
    n = 80
    tri = np.full((n, n), UNKNOWN, np.uint8)
    tri[10:70, 10:40] = FREE                       # a known room whose right half is unexplored
    geometry = GridGeometry(settings.mapping.resolution_m, -2.0, -2.0, n, n)
    snapshot = snapshot_from_tri(tri, geometry, (-0.75, 0.0), 0.0, settings.robot, settings.mapping)
    throwaway = make_explorer(explorer, settings.explore, 0)    # dqn / hybrid: its ONNX session is loaded and run
    throwaway.step(snapshot, 0.0, 0.0)                            # (the real explorer's session runs once on load)
    try:
        path = AStarPlanner(settings.planner).plan(snapshot, (-0.75, 0.0), (-0.6, 0.3))
    except Exception:          # a warm-up scene the planner dislikes must not stop the robot from starting
        path = None
    DwaController(settings.robot, settings.controller).step(snapshot, Pose2D(0.0, -0.75, 0.0, 0.0), (0.0, 0.0),
                                                            path, 0.0)
    return time.perf_counter() - t0

