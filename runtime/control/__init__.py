"""Local control: DWA trajectory generator (dwa.py), exact footprint check (footprint.py), critics (critics/),
and the controller that ties them together (controller.py)."""
from .config import ControllerConfig
from .controller import DwaController, DwaDebug, NoLegalTrajectory, goal_reached
from .dwa import VelocityWindow, velocity_window
from .footprint import warm_up

__all__ = ["ControllerConfig", "DwaController", "DwaDebug", "NoLegalTrajectory", "goal_reached", "VelocityWindow",
           "velocity_window", "warm_up"]
