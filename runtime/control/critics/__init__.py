"""DWA critics, one per file, each with a ``scale`` (see base.py for the contract)."""
from .base import Critic, CriticContext, CriticResult, Rollouts
from .forward_preference import ForwardPreferenceConfig, ForwardPreferenceCritic
from .goal_distance import GoalDistanceConfig, GoalDistanceCritic
from .inflation import InflationConfig, InflationCritic
from .obstacle_clearance import ObstacleClearanceConfig, ObstacleClearanceCritic
from .oscillation import OscillationConfig, OscillationCritic
from .padding_escape import PaddingEscapeConfig, PaddingEscapeCritic
from .path_alignment import PathAlignmentConfig, PathAlignmentCritic

__all__ = ["Critic", "CriticContext", "CriticResult", "Rollouts", "ForwardPreferenceConfig",
           "ForwardPreferenceCritic", "GoalDistanceConfig", "GoalDistanceCritic", "InflationConfig",
           "InflationCritic", "ObstacleClearanceConfig", "ObstacleClearanceCritic", "OscillationConfig",
           "OscillationCritic", "PaddingEscapeConfig", "PaddingEscapeCritic", "PathAlignmentConfig",
           "PathAlignmentCritic"]
