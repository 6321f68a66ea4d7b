"""All runtime settings in one document: one TOML table per stage (``configs/robot.toml`` documents each value).

Each table is owned by its stage's config dataclass; this module only composes them, so an unknown key or a wrong
type anywhere is a one-line ``ConfigError`` naming it (``mapping.resolution_m: expected float, got str``).
Tables that belong to other tools (``[sim]`` for the simulator) are handed back untouched by ``split``.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from drivers.scout.config import BaseConfig
from drivers.vlp16.config import Vlp16Config

from .autonomy import AutonomyConfig
from .config import ConfigError, from_dict, read_toml
from .control.config import ControllerConfig
from .explore.config import ExploreConfig
from .mapping.config import MappingConfig
from .planning.config import PlannerConfig
from .robot import RobotGeometry
from .safety import SafetyConfig
from .telemetry_config import TelemetryConfig


@dataclass(frozen=True)
class Settings:
    robot: RobotGeometry = field(default_factory=RobotGeometry)
    lidar: Vlp16Config = field(default_factory=Vlp16Config)
    base: BaseConfig = field(default_factory=BaseConfig)
    mapping: MappingConfig = field(default_factory=MappingConfig)
    explore: ExploreConfig = field(default_factory=ExploreConfig)
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    autonomy: AutonomyConfig = field(default_factory=AutonomyConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    telemetry: TelemetryConfig = field(default_factory=TelemetryConfig)


def split(data: dict, foreign: tuple[str, ...]) -> tuple[dict, dict]:
    """(runtime tables, the ``foreign`` tables) of a parsed document."""
    mine = {k: v for k, v in data.items() if k not in foreign}
    theirs = {k: v for k, v in data.items() if k in foreign}
    return mine, theirs


def settings_from_dict(data: dict) -> Settings:
    return from_dict(Settings, data)


def load_settings(path: str | Path | None, foreign: tuple[str, ...] = ()) -> tuple[Settings, dict]:
    """Settings from a TOML file (defaults when ``path`` is None) and the foreign tables it also held."""
    if path is None:
        return Settings(), {}
    mine, theirs = split(read_toml(path), foreign)
    try:
        return settings_from_dict(mine), theirs
    except ConfigError as exc:
        raise ConfigError(f"{Path(path).name}: {exc}") from None
