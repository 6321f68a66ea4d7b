"""``hexplore bench sim``: how much faster than real time one whole lock-step run goes, and where the time goes.

One closed-loop run (the same ``LockstepSim`` as ``hexplore sim --mode lockstep``: same stage rates, same bytes)
from start to its own end (the explorer's ``Done``, or the budget), then:

- ``speed_x`` = sim seconds / wall seconds over the whole run (the issue's figure), and ``cpu_speed_x`` = sim
  seconds / this process's CPU seconds over the same span, which is what the code costs when the machine is shared
  (the wall figure then also holds the time other processes had the CPU; the load average is printed with it);
- the per-stage table: the runtime's stages as ``Runtime`` times them (CAN, lidar decode, map + decide, control)
  and the simulator's side (base + world, sensor, coverage sampling), each with calls, total seconds, mean
  milliseconds, milliseconds per simulated second and its share of the wall time.

The default map is the median dev map by free cells (``../shared/maps/dev/dm_train_img_312.yaml``), the default
explorer ``frontier``, seed 1. Start-up (maps, kernels from numba's cache) is not timed. Exits 0 whatever the speed.
"""
from __future__ import annotations

import os
import time
from pathlib import Path

from runtime.cli import CliError, json_dumps

from drivers.sim.harness.lockstep import LockstepSim, RunResult, RunSpec
from drivers.sim.harness.runs import SENSORS, RunError, check_explorer, consistent, load_config

def _bundled_map() -> Path:
    from .captures import bundled_map
    return bundled_map()
RUNTIME_STAGES = ("can", "lidar", "map_and_decide", "control")


def register_bench_sim(commands) -> None:
    p = commands.command("bench", "sim", "one whole lock-step run: sim seconds / wall seconds and the per-stage "
                         "table", _command, group_help="benchmarks (print numbers)")
    p.add_argument("--map", type=Path, default=None, metavar="MAP.yaml",
                   help="ground-truth map with a start pose (default: the bundled map; the issues' figures use the "
                        "median dev map, ../shared/maps/dev/dm_train_img_312.yaml)")
    p.add_argument("--sensor", choices=SENSORS, default="packets")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--explorer", default="frontier")
    p.add_argument("--config", type=Path, metavar="FILE", help="TOML with runtime tables and [sim]")
    p.add_argument("--max-sim-s", type=float, default=7200.0, metavar="S", help="sim-time budget (default 7200)")
    p.add_argument("--json", type=Path, metavar="FILE", help="also write the figures as one JSON object")


def _command(args) -> int:
    from drivers.sim.harness.commands import _check_map
    if args.map is None:
        args.map = _bundled_map()
    if not args.max_sim_s > 0:
        raise CliError("--max-sim-s must be > 0")
    if not args.map.exists():
        raise CliError(f"{args.map}: no such map file (pass --map MAP.yaml)")
    _check_map(args.map)
    try:
        check_explorer(args.explorer)
    except RunError as exc:
        raise CliError(str(exc)) from None
    settings, sim = consistent(*load_config(args.config), args.sensor)
    spec = RunSpec(map_yaml=args.map, explorer=args.explorer, seed=args.seed, max_sim_s=args.max_sim_s)
    run = LockstepSim(spec, settings, sim)
    cpu0 = time.process_time()
    result = run.run()
    figures = bench_figures(result, time.process_time() - cpu0)
    print(format_figures(figures))
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json_dumps(figures, indent=1) + "\n")
    return 0


def bench_figures(result: RunResult, cpu_s: float) -> dict:
    """The run's speed and per-stage table as one JSON-able dict (``stages``: name -> calls, total_s, mean_ms,
    ms_per_sim_s, share of wall)."""
    sim_s, wall_s = result.sim_s, result.wall_s
    rows: dict[str, dict] = {}

    def row(name: str, calls: int, total_s: float) -> None:
        rows[name] = {"calls": int(calls), "total_s": round(total_s, 4),
                      "mean_ms": round(1e3 * total_s / max(calls, 1), 4),
                      "ms_per_sim_s": round(1e3 * total_s / max(sim_s, 1e-9), 3),
                      "share": round(total_s / max(wall_s, 1e-9), 4)}

    runtime = result.sim_stage_times.get("runtime", {"calls": 0, "total_s": 0.0})
    inside = 0.0
    for name in RUNTIME_STAGES:
        stage = result.stage_times.get(name)
        if stage is not None:
            row(f"runtime.{name}", stage["calls"], stage["total_s"])
            inside += stage["total_s"]
    row("runtime.other", runtime["calls"], max(runtime["total_s"] - inside, 0.0))
    measured = runtime["total_s"]
    for name, stage in sorted(result.sim_stage_times.items()):
        if name != "runtime":
            row(name, stage["calls"], stage["total_s"])
            measured += stage["total_s"]
    row("loop.other", 1, max(wall_s - measured, 0.0))
    load = os.getloadavg() if hasattr(os, "getloadavg") else None
    return {
        "map": result.spec.map_yaml.stem, "explorer": result.spec.explorer, "seed": result.spec.seed,
        "sensor": result.sim.sensor if result.sim is not None else None, "mode": "lockstep",
        "termination": result.termination, "sim_s": round(sim_s, 3), "wall_s": round(wall_s, 3),
        "speed_x": round(sim_s / max(wall_s, 1e-9), 2), "cpu_s": round(cpu_s, 3),
        "cpu_speed_x": round(sim_s / max(cpu_s, 1e-9), 2), "decisions": len(result.runtime.autonomy.decisions),
        "collisions": int(result.collisions), "load_average": [round(x, 2) for x in load] if load else None,
        "cpus": os.cpu_count(), "stages": rows,
    }


def format_figures(f: dict) -> str:
    load = " ".join(f"{x:.2f}" for x in f["load_average"]) if f["load_average"] else "n/a"
    lines = [f"{f['map']}/{f['explorer']} seed {f['seed']} {f['sensor']} lockstep: {f['termination']} after "
             f"{f['sim_s']:.1f} s sim in {f['wall_s']:.2f} s wall = {f['speed_x']:.1f}x real time "
             f"(CPU {f['cpu_s']:.2f} s = {f['cpu_speed_x']:.1f}x; load average {load} on {f['cpus']} CPUs)",
             f"{'stage':<24}{'calls':>8}{'total_s':>10}{'mean_ms':>10}{'ms/sim_s':>10}{'share':>8}"]
    for name, r in f["stages"].items():
        lines.append(f"{name:<24}{r['calls']:>8}{r['total_s']:>10.3f}{r['mean_ms']:>10.3f}{r['ms_per_sim_s']:>10.2f}"
                     f"{100 * r['share']:>7.1f}%")
    return "\n".join(lines)
