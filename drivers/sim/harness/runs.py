"""One simulated run from arguments to files: the code ``hexplore sim`` and ``hexplore bench explore`` share."""
from __future__ import annotations

import dataclasses
import hashlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from runtime.config import ConfigError, from_dict, read_toml
from runtime.explore.base import resolve
from runtime.settings import Settings, settings_from_dict, split

from drivers.sim.harness.lockstep import LockstepSim, RunResult, RunSpec
from drivers.sim.harness.observable import observable_fraction, passable_clearance_m
from drivers.sim.harness.outputs import write_run
from drivers.sim.sim_config import SimSensorConfig

MODES = ("lockstep", "realtime")
SENSORS = ("packets", "scan2d")


class RunError(Exception):
    """A run that cannot start (unknown explorer, missing model, bad map); one line."""


@dataclass(frozen=True)
class RunOptions:
    mode: str = "lockstep"
    sensor: str = "packets"
    speed: float = 1.0
    record_dir: Path | None = None


def load_config(path: str | Path | None) -> tuple[Settings, SimSensorConfig]:
    """configs/sim.toml style: runtime tables plus ``[sim]``; defaults when ``path`` is None."""
    if path is None:
        return Settings(), SimSensorConfig()
    mine, theirs = split(read_toml(path), ("sim",))
    try:
        return settings_from_dict(mine), from_dict(SimSensorConfig, theirs.get("sim", {}), "sim")
    except ConfigError as exc:
        raise ConfigError(f"{Path(path).name}: {exc}") from None


def check_explorer(name: str, settings: Settings | None = None) -> None:
    """Refuse an explorer that cannot run here, with one line (nothing silently falls back). With ``settings``
    it is also built once (``dqn`` loads and checks its model: a missing, corrupt or mismatched one is refused)."""
    try:
        factory = resolve(name)
        if settings is not None:
            factory(settings.explore, 0)
    except Exception as exc:  # unknown name, missing model, import failure: all one line
        raise RunError(f"explorer '{name}' cannot run: {' '.join(str(exc).split()) or type(exc).__name__}") from None


def with_model(settings: Settings, model: str | Path | None) -> Settings:
    """``--model FILE``: the learned explorers' ONNX model (``[explore.policy] model_path``)."""
    if model is None:
        return settings
    policy = dataclasses.replace(settings.explore.policy, model_path=str(Path(model).resolve()))
    return dataclasses.replace(settings, explore=dataclasses.replace(settings.explore, policy=policy))


def consistent(settings: Settings, sim: SimSensorConfig, sensor: str) -> tuple[Settings, SimSensorConfig]:
    """The robot's configured lidar must be the simulated one: same mount, same effective range."""
    sim = dataclasses.replace(sim, sensor=sensor)
    lidar = dataclasses.replace(settings.lidar, mount=sim.mount)
    projection = dataclasses.replace(settings.mapping.projection, max_range_m=sim.range.max_range_m)
    mapping = dataclasses.replace(settings.mapping, projection=projection)
    return dataclasses.replace(settings, lidar=lidar, mapping=mapping), sim


def run_once(spec: RunSpec, settings: Settings, sim: SimSensorConfig, options: RunOptions) -> RunResult:
    check_explorer(spec.explorer)
    settings, sim = consistent(settings, sim, options.sensor)
    if options.mode == "realtime":
        from drivers.sim.harness.realtime import run_realtime          # the cross-process mode (child process + UDP + multicast CAN)
        return run_realtime(spec, settings, sim, speed=options.speed, record_dir=options.record_dir)
    return LockstepSim(spec, settings, sim, record_dir=options.record_dir).run()


def summarize(result: RunResult, mode: str) -> dict:
    """summary.json's figures that come from the run itself (the map-derived ones are added by the writer)."""
    settings, sim = result.settings, result.sim
    autonomy = result.runtime.autonomy
    ms = np.array([d.ms for d in autonomy.decisions], dtype=np.float64)
    rescues = getattr(autonomy.explorer, "rescues", None)
    dqn_goals = getattr(autonomy.explorer, "dqn_goals", None)
    clearance = passable_clearance_m(settings.robot, settings.mapping.inflation_margin_m)
    model = getattr(autonomy.explorer, "model_path", None)
    return {
        "map": result.spec.map_yaml.stem,
        "explorer": result.spec.explorer,
        "observable_fraction": round(observable_fraction(result.world.truth, clearance, sim.range.max_range_m), 6),
        "distance_to_target_m": None if result.distance_to_target_m is None else round(result.distance_to_target_m, 3),
        "decisions": int(len(ms)),
        "rescues": int(rescues) if rescues is not None else 0,
        "dqn_goals": int(dqn_goals) if dqn_goals is not None else 0,
        "collisions": int(result.collisions),
        "decision_ms_p50": round(float(np.percentile(ms, 50)), 4) if len(ms) else None,
        "decision_ms_p99": round(float(np.percentile(ms, 99)), 4) if len(ms) else None,
        "decision_ms_by_source": decision_ms_by_source(autonomy.decisions),
        "termination": result.termination,
        "sim_s": round(result.sim_s, 3),
        "wall_s": round(result.wall_s, 3),
        "mode": mode,
        "sensor": sim.sensor,
        "localization": result.spec.localization,
        "model_sha256": _sha256(model) if model else None,
        "details": {
            "target": result.spec.target,
            "seed": result.spec.seed,
            "speed_x_realtime": round(result.sim_s / result.wall_s, 2) if result.wall_s > 0 else None,
            "odometry_drift_m": round(result.odometry_drift_m, 4),
            "goal_outcomes": dict(autonomy.outcomes),
            "travelled_odometry_m": round(autonomy.travelled_m, 3),
            "stage_times": result.stage_times,
            "events": _event_counts(result),
            "rescue_reasons": dict(getattr(autonomy.explorer, "rescue_reasons", {})),
            "realtime": getattr(result, "realtime", None),
        },
    }


def decision_ms_by_source(decisions) -> dict[str, dict]:
    """Decision time (ms) of the explorer calls that produced a goal, by the goal's source:
    ``{"dqn": {"p50", "p99", "n"}, "rescue": {...}}`` (``frontier`` for the frontier explorer, and so on)."""
    by: dict[str, list[float]] = {}
    for d in decisions:
        if d.result == "goal":
            by.setdefault(getattr(d, "source", "") or "unknown", []).append(d.ms)
    return {k: {"p50": round(float(np.percentile(v, 50)), 4), "p99": round(float(np.percentile(v, 99)), 4),
                "n": len(v)} for k, v in sorted(by.items())}


def write_outputs(out_dir: Path, result: RunResult, mode: str) -> dict:
    grid = result.runtime.autonomy.map.grid
    summary = summarize(result, mode)
    return write_run(out_dir, result.world.truth, grid.tri, grid.geometry, result.world.start, result.trajectory,
                     summary, curve=result.curve)


def _event_counts(result: RunResult) -> dict[str, int]:
    counts: dict[str, int] = {}
    for e in result.runtime.events:
        counts[e.kind] = counts.get(e.kind, 0) + 1
    return counts


def _sha256(path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()
