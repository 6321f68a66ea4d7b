"""Global planning: A* on the map stage's inflated grid (see astar.py)."""
from .astar import AStarPlanner, cost_lut, plan, warm_up
from .config import PlannerConfig
from .failures import GoalOccupied, NoPathFound, PlannerTimedOut, PlanningFailure, StartOccupied

__all__ = ["plan", "AStarPlanner", "warm_up", "cost_lut", "PlannerConfig", "PlanningFailure", "StartOccupied", "GoalOccupied",
           "NoPathFound", "PlannerTimedOut"]
