"""What a live run leaves behind: ``map.yaml`` + ``map.png`` (the runtime's own grid in ``odom``, trinary
0/205/254) and ``summary.json`` (why it ended, distances and times, the 0x111 intervals, lidar drops, memory,
the loops' lag and step times). JSON never holds NaN: a figure that does not exist is null."""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from .live import LiveResult, LiveRun, rss_mb
from .mapping.grid_io import save_grid


def lidar_drops(stats: dict) -> int:
    """Packets lost before the runtime saw them (the kernel's SO_RXQ_OVFL count, gaps in the sensor's own
    timestamps where the source counts them) plus revolutions the ingest queue had to drop."""
    return int(stats.get("kernel_drops", 0) + stats.get("missing", 0) + stats.get("revolutions_dropped", 0))


def decision_times(decisions) -> dict:
    by_source: dict[str, list[float]] = {}
    for d in decisions:
        by_source.setdefault(d.source or "done", []).append(d.ms)
    return {k: {"n": len(v), "p50_ms": round(float(np.percentile(v, 50)), 3),
                "p99_ms": round(float(np.percentile(v, 99)), 3), "max_ms": round(max(v), 3)}
            for k, v in sorted(by_source.items())}


def clean(value):
    """NaN / inf -> None, recursively (``json.dumps(allow_nan=False)`` then holds)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {str(k): clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [clean(v) for v in value]
    if isinstance(value, (np.floating, np.integer)):
        return clean(value.item())
    return value


def summarize(run: LiveRun, result: LiveResult, *, explorer: str, warm_s: float, wall_s: float) -> dict:
    rt = run.runtime
    auto, sup = rt.autonomy, rt.supervisor
    phases = result.phases
    explore_t0 = phases.get("exploring")
    explore_t1 = phases.get("returning", phases.get("done", phases.get("faulted")))
    end = result.ended_s - result.started_s
    return_s = (phases.get("done", end) - phases["returning"]) if "returning" in phases else None
    lidar = dict(run.lidar.stats)
    memory = rss_mb()
    mem = [m for m in result.memory if m[1] is not None]
    return clean({
        "end_reason": result.end_reason,
        "supervisor_state": sup.state.value,
        "explorer": explorer,
        "explorer_done": None if auto.done is None else {"reason": auto.done.reason, "detail": auto.done.detail},
        "duration_s": round(end, 3),
        "wall_s": round(wall_s, 3),
        "warm_up_s": round(warm_s, 3),
        "odometry_path_m": round(auto.travelled_m, 3),
        "exploration_s": None if explore_t0 is None else round((explore_t1 if explore_t1 is not None else end)
                                                                - explore_t0, 3),
        "return_s": None if return_s is None else round(return_s, 3),
        "return_m": None if auto.return_start_m is None else round(auto.travelled_m - auto.return_start_m, 3),
        "phases_s": phases,
        "command_interval": run.driver.command_intervals.summary_ms(),
        "lidar": {"drops": lidar_drops(lidar), **lidar},
        "memory": {**memory, "timeline": mem,
                   "growth_mb_after_2min": round(mem[-1][1] - _at(mem, 120.0), 1) if mem and _at(mem, 120.0)
                   is not None else None},
        "loops": {"main": result.keeper, "stages": rt.times.table(),
                  "lidar": {"busy_s": round(getattr(run.lidar, "busy_s", 0.0), 3),
                            "max_step_ms": round(1e3 * getattr(run.lidar, "max_step_s", 0.0), 3)},
                  "can": {"reopens": run.driver.reopens, **run.driver.slot_lag.summary(),
                          **vars(run.driver.stage.stats)}},
        "decisions": decision_times(auto.decisions),
        "goal_outcomes": dict(auto.outcomes),
        "recoveries": auto.recoveries,
        "events": dict(rt.event_counts),
        "health": rt.health.table(result.ended_s),
    })


def _at(timeline: list, t_s: float):
    later = [m for t, m in timeline if t >= t_s]
    return later[0] if later else None


def write_outputs(out: Path, run: LiveRun, result: LiveResult, request, *, warm_s: float, wall_s: float) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    grid = run.runtime.autonomy.map.grid
    save_grid(out / "map.yaml", grid.tri, grid.geometry, extra={"frame": "odom"}, image_name="map.png")
    summary = summarize(run, result, explorer=getattr(run.runtime.autonomy.explorer, "name", str(request.explorer)),
                        warm_s=warm_s, wall_s=wall_s)
    (out / "summary.json").write_text(json.dumps(summary, indent=1, allow_nan=False, default=str) + "\n")
    return summary
