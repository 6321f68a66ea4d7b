"""The shipped config files load through the real loaders, document every value, and say what they claim."""
from __future__ import annotations

import dataclasses
import re
import tomllib

from drivers.sim.harness.runs import load_config
from runtime.explore.config import ExploreConfig
from runtime.settings import Settings, load_settings
from tests.conftest import REPO

CONFIGS = REPO / "configs"


def _keys(obj, prefix=""):
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if dataclasses.is_dataclass(value):
            yield from _keys(value, f"{prefix}{f.name}.")
        else:
            yield f"{prefix}{f.name}"


def _toml_keys(table, prefix=""):
    for k, v in table.items():
        if isinstance(v, dict):
            yield from _toml_keys(v, f"{prefix}{k}.")
        else:
            yield f"{prefix}{k}"


def test_robot_toml_is_complete_and_documented():
    settings, _ = load_settings(CONFIGS / "robot.toml")
    data = tomllib.loads((CONFIGS / "robot.toml").read_text())
    assert set(_toml_keys(data)) == set(_keys(Settings()))          # every setting is listed, nothing stale
    for line in (CONFIGS / "robot.toml").read_text().splitlines():
        if re.match(r"^\w+ = ", line):
            assert "#" in line, f"undocumented: {line}"
    assert settings.lidar.bind_address == "0.0.0.0"                   # the sensor broadcasts
    assert (settings.base.bus.interface, settings.base.bus.channel) == ("socketcan", "can0")


def test_bench_toml_holds_the_defaults_so_every_default_run_is_the_documented_one():
    settings, _ = load_config(CONFIGS / "bench.toml")
    assert settings.explore == ExploreConfig()
    assert settings.explore.explore_lite.potential_scale == 3.0 and settings.explore.explore_lite.gain_scale == 1.0
    assert settings.explore.explore_lite.min_frontier_size_m == 0.75
    assert settings.explore.rrt.meanshift_bandwidth_m == 0.3 and settings.explore.rrt.info_multiplier == 3.0


def test_sim_toml_loads_and_matches_the_simulator_defaults():
    from drivers.sim.sim_config import SimSensorConfig
    settings, sim = load_config(CONFIGS / "sim.toml")
    assert sim == SimSensorConfig()
    assert (sim.range.min_range_m, sim.range.max_range_m) == (0.3, 4.0)


def test_holdout_split_is_sixty_dev_maps():
    names = [ln.strip() for ln in (CONFIGS / "splits" / "dev_holdout.txt").read_text().splitlines()
             if ln.strip() and not ln.startswith("#")]
    assert len(names) == len(set(names)) == 60
    assert all(re.fullmatch(r"(dm|he)_[\w]+", n) for n in names)
