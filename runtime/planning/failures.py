"""Typed planning failures.

``plan()`` returns a Path or raises one of these. They are ordinary outcomes (a goal inside the inflation, a goal
behind unknown space, a query that ran past its budget), not bugs: the caller tells the explorer (blacklist the
goal, or retry later) and keeps running. Each carries the cells involved and a one-line ``str``.
"""
from __future__ import annotations


class PlanningFailure(Exception):
    """Base class: any reason ``plan()`` produced no path."""

    def __init__(self, message: str, *, start_cell: tuple[int, int], goal_cell: tuple[int, int],
                 expansions: int = 0) -> None:
        super().__init__(message)
        self.start_cell = start_cell      # (iy, ix)
        self.goal_cell = goal_cell        # (iy, ix)
        self.expansions = expansions      # nodes the search closed before it gave up


class StartOccupied(PlanningFailure):
    """The start cell is lethal, unknown (when unknown is not traversable) or outside the grid."""

    def __init__(self, message: str, *, reason: str, **kw) -> None:
        super().__init__(message, **kw)
        self.reason = reason              # "lethal" | "unknown" | "outside_grid"


class GoalOccupied(PlanningFailure):
    """The goal cell is lethal, unknown (when unknown is not traversable) or outside the grid."""

    def __init__(self, message: str, *, reason: str, **kw) -> None:
        super().__init__(message, **kw)
        self.reason = reason              # "lethal" | "unknown" | "outside_grid"


class NoPathFound(PlanningFailure):
    """The search exhausted every cell connected to the start without reaching the goal."""


class PlannerTimedOut(PlanningFailure):
    """The search hit ``max_expansions`` or the caller's deadline before it finished."""

    def __init__(self, message: str, *, reason: str, **kw) -> None:
        super().__init__(message, **kw)
        self.reason = reason              # "max_expansions" | "deadline"
