"""The explorer interface, what explorers expose for telemetry, and the registry by name.

An explorer is a stage: ``step(snapshot, now_s, travelled_m)`` returns a new ``Goal``, a ``Done`` (sticky: every
later step returns the same one) or ``None`` (keep the current goal, or wait). The app reports what became of each
goal with ``report(goal, outcome)``; ``failed`` means the planner/controller could not get there (blacklist it),
``preempted`` means something else replaced it and is never a failure. Explorers read no clock: ``now_s`` is
handed in, so live, simulated and replayed runs drive the same code.

Names resolve through ``BUILTIN`` (``"name": "module:factory"``, imported on first use) and the
``hexplore.explorers`` entry-point group, so another part of the project adds an explorer with one line here or
in its own package metadata. A factory is called as ``factory(config, rng_seed)``.
"""
from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from importlib.metadata import entry_points
from typing import Any, Callable, Literal, Protocol

import numpy as np

from ..mapping.snapshot import MapSnapshot
from ..messages import Done, Goal

GoalOutcome = Literal["reached", "failed", "preempted"]
OUTCOMES = ("reached", "failed", "preempted")

BUILTIN: dict[str, str] = {
    "frontier": "runtime.explore.frontier:FrontierExplorer",
    "explore-lite": "runtime.explore.explore_lite:ExploreLiteExplorer",
    "nearest": "runtime.explore.nearest:NearestExplorer",
    "rrt": "runtime.explore.rrt:RrtExplorer",
    "dqn": "runtime.policy.explorer:dqn",
    "hybrid": "runtime.policy.explorer:hybrid",
    "hybrid-untrained": "runtime.policy.explorer:hybrid_untrained",
}
ENTRY_POINT_GROUP = "hexplore.explorers"

def _no_cells() -> np.ndarray:
    return np.zeros((0, 2), dtype=np.int32)


def _no_xy() -> np.ndarray:
    return np.zeros((0, 2), dtype=np.float64)


def _no_cost() -> np.ndarray:
    return np.zeros(0, dtype=np.float64)


@dataclass(frozen=True)
class Considered:
    """What a step looked at, for telemetry and tests. ``costs`` are the explorer's own (lower is better; rrt
    reports minus its revenue); ``skipped[i]`` says why candidate i was not taken ("" if it was not looked at)."""
    stamp_s: float
    status: str                                    # "goal", "keep", "wait", "done:<reason>"
    frontier_cells: np.ndarray = field(default_factory=_no_cells)   # (N, 2) int32 (iy, ix)
    clusters_xy_m: np.ndarray = field(default_factory=_no_xy)       # (K, 2) centres / centroids / filtered points
    candidates_xy_m: np.ndarray = field(default_factory=_no_xy)     # (M, 2) goals scored, before the adapter
    costs: np.ndarray = field(default_factory=_no_cost)             # (M,)
    skipped: tuple[str, ...] = ()
    chosen: int = -1                               # index into candidates, -1 if none
    extra: dict = field(default_factory=dict)


class Explorer(Protocol):
    name: str

    @property
    def last(self) -> Considered | None: ...

    def step(self, snapshot: MapSnapshot, now_s: float, travelled_m: float) -> Goal | Done | None: ...

    def report(self, goal: Goal, outcome: str) -> None: ...


class UnknownExplorer(ValueError):
    """A name no registry knows; the message lists the known ones (one line, for the CLI)."""


Factory = Callable[[Any, int], Explorer]


def _plugins() -> dict[str, Any]:
    return {ep.name: ep for ep in entry_points(group=ENTRY_POINT_GROUP)}


def explorer_names() -> list[str]:
    return sorted(set(BUILTIN) | set(_plugins()))


def resolve(name: str) -> Factory:
    if name in BUILTIN:
        module, attr = BUILTIN[name].split(":")
        return getattr(importlib.import_module(module), attr)
    plugin = _plugins().get(name)
    if plugin is not None:
        return plugin.load()
    raise UnknownExplorer(f"unknown explorer {name!r} (known: {', '.join(explorer_names())})")


def make_explorer(name: str, config: Any = None, rng_seed: int = 0) -> Explorer:
    """An explorer by name. ``config`` is an ``ExploreConfig`` for the built-in ones (None = defaults)."""
    return resolve(name)(config, rng_seed)


def check_outcome(outcome: str) -> None:
    if outcome not in OUTCOMES:
        raise ValueError(f"outcome must be one of {', '.join(OUTCOMES)} (got {outcome!r})")
