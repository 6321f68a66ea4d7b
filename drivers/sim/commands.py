"""Simulator and benchmark commands, plugged into the CLI through the ``hexplore.commands`` entry point so that
``runtime/`` never imports ``drivers.sim``:

- ``hexplore sim --map MAP.yaml ...``: one closed-loop run (lock-step or realtime), optional --out / --record;
- ``hexplore sim devices --map MAP.yaml ...``: the simulated devices alone, for a runtime in another process;
- ``hexplore bench explore --maps PATH... --explorer NAME ... --out DIR``: every explorer on every map;
- ``hexplore demo``: the simulator explores the bundled map and writes the map picture.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

from runtime.cli import CliError

from .closed_loop import RunSpec
from .runs import (MODES, SENSORS, RunError, RunOptions, check_explorer, load_config, run_once, with_model,
                   write_outputs)

DEMO_MAP = Path(__file__).resolve().parent / "maps" / "dm_train_img_1605_c10.yaml"


def register(commands) -> None:
    p = commands.top("sim", "run the runtime against the simulated robot on a map (ROS map_server YAML + PNG)",
                     _sim)
    _run_arguments(p)
    p.add_argument("--map", type=Path, metavar="MAP.yaml", help="ground-truth map (with a start pose)")
    p.add_argument("--explorer", default="hybrid", help="goal chooser (default: hybrid, the paper's DQN + rescue)")
    p.add_argument("--record", type=Path, metavar="DIR", help="write lidar.pcap, can.log and meta.json here")
    p.add_argument("--out", type=Path, metavar="DIR", help="write map.png, trajectory.csv, summary.json, ... here")
    sub = p.add_subparsers(dest="sim_command", metavar="[devices]")
    try:
        from .devices import add_devices_arguments, run_devices
    except ImportError:        # the devices process lands with the realtime mode
        pass
    else:
        d = sub.add_parser("devices", help="the simulated VLP-16 (UDP) and Scout base (udp_multicast CAN) alone")
        add_devices_arguments(d)
        d.set_defaults(handler=run_devices)

    b = commands.command("bench", "explore", "run explorers on maps and write the benchmark files", _bench_explore,
                         group_help="benchmarks")
    _run_arguments(b)
    b.add_argument("--maps", nargs="+", required=True, type=Path, metavar="PATH",
                   help="map YAML files or folders of them")
    b.add_argument("--explorer", action="append", required=True, metavar="NAME", help="repeat for several")
    b.add_argument("--out", required=True, type=Path, metavar="DIR")
    b.add_argument("--json", type=Path, metavar="FILE", help="all summaries as {rows, args}")
    b.add_argument("--jobs", type=int, default=1, help="runs in parallel (processes; default 1)")
    try:
        from .bench_latency import register_bench_latency
    except ImportError:
        pass
    else:
        register_bench_latency(commands)
    from .bench_sim import register_bench_sim
    register_bench_sim(commands)
    from .maps_import import register_maps
    register_maps(commands)

    demo = commands.top("demo", "explore the bundled map in the simulator and write the map picture", _demo)
    demo.add_argument("--out", type=Path, default=Path("out/demo"), metavar="DIR")
    demo.add_argument("--sensor", choices=SENSORS, default="packets")
    demo.add_argument("--explorer", default="hybrid", help="goal chooser (default: hybrid)")


def _run_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--mode", choices=MODES, default="lockstep")
    p.add_argument("--sensor", choices=SENSORS, default="packets")
    p.add_argument("--speed", type=float, default=1.0, help="realtime mode: run the devices' clock N x faster")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--localization", choices=("odometry", "truth"), default="odometry")
    p.add_argument("--config", type=Path, metavar="FILE", help="TOML with runtime tables and [sim] (configs/sim.toml)")
    p.add_argument("--target", type=float, default=0.95, help="coverage whose distance is reported")
    p.add_argument("--max-distance", type=float, default=1500.0, metavar="M", help="travel budget (default 1500 m)")
    p.add_argument("--max-sim-s", type=float, default=7200.0, metavar="S", help="sim-time budget")
    p.add_argument("--slip", type=float, default=0.0, help="simulated wheel scrub (0 = none)")
    p.add_argument("--model", type=Path, metavar="FILE.onnx",
                   help="the dqn / hybrid explorers' ONNX model (default: runtime/models/hexplore_dqn.onnx)")


def _spec(args, map_yaml: Path, explorer: str) -> RunSpec:
    if args.speed <= 0 or args.max_distance <= 0 or args.max_sim_s <= 0 or not 0 < args.target <= 1:
        raise CliError("--speed, --max-distance and --max-sim-s must be > 0 and --target in (0, 1]")
    return RunSpec(map_yaml=map_yaml, explorer=explorer, seed=args.seed, localization=args.localization,
                   max_distance_m=args.max_distance, max_sim_s=args.max_sim_s, target=args.target, slip=args.slip)


def _check_map(path: Path) -> None:
    from runtime.mapping.mapio import MapFileError, load_map
    try:
        m = load_map(path)
    except MapFileError as exc:
        raise CliError(str(exc)) from None
    if m.start is None:
        raise CliError(f"{path}: no start pose (add 'start: [x, y, theta]' to the YAML)")


def _sim(args) -> int:
    if args.map is None:
        raise CliError("sim: --map MAP.yaml is required")
    _check_map(args.map)
    settings, sim = load_config(args.config)
    settings = with_model(settings, getattr(args, "model", None))
    spec = _spec(args, args.map, args.explorer)
    try:
        check_explorer(spec.explorer, settings)
        result = run_once(spec, settings, sim, RunOptions(args.mode, args.sensor, args.speed, args.record))
    except RunError as exc:
        raise CliError(str(exc)) from None
    line = (f"{spec.map_yaml.stem}/{spec.explorer}: {result.termination} after {result.sim_s:.1f} s sim "
            f"({result.sim_s / max(result.wall_s, 1e-9):.1f}x real time), {len(result.runtime.autonomy.decisions)} "
            f"decisions, {result.collisions} collisions")
    if spec.localization == "odometry":
        line += f", odometry drift {result.odometry_drift_m * 100:.1f} cm"
    if args.out is not None:
        summary = write_outputs(args.out, result, args.mode)
        line += (f"; coverage {summary['coverage']:.3f} of free cells (observable {summary['observable_fraction']:.3f}),"
                 f" path {summary['path_length_m']:.1f} m -> {args.out}")
    print(line)
    return 0


def _demo(args) -> int:
    ns = argparse.Namespace(map=DEMO_MAP, explorer=args.explorer, mode="lockstep", sensor=args.sensor, speed=1.0,
                            seed=0, localization="odometry", config=None, target=0.95, max_distance=300.0,
                            max_sim_s=900.0, slip=0.0, record=None, out=args.out, model=None)
    code = _sim(ns)
    print(f"map picture: {args.out / 'trajectory.png'} (runtime map over the truth, path in blue); "
          f"grid: {args.out / 'map.png'}")
    return code


def _bench_explore(args) -> int:
    from .bench_explore import run_bench
    maps = _expand_maps(args.maps)
    settings = with_model(load_config(args.config)[0], args.model)
    for name in args.explorer:
        try:
            check_explorer(name, settings)
        except RunError as exc:
            raise CliError(str(exc)) from None
    for m in maps:
        _check_map(m)
    if args.jobs < 1:
        raise CliError("--jobs must be >= 1")
    rows = run_bench(maps, args.explorer, args, config_path=args.config)
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        serial = {k: (str(v) if isinstance(v, Path) else [str(x) for x in v] if isinstance(v, list) else v)
                  for k, v in vars(args).items() if k != "handler" and not k.startswith("_")}
        args.json.write_text(json.dumps({"rows": rows, "args": serial}, indent=1) + "\n")
    return 0


def _expand_maps(paths: list[Path]) -> list[Path]:
    out: list[Path] = []
    for p in paths:
        if p.is_dir():
            found = sorted(p.glob("*.yaml"))
            if not found:
                raise CliError(f"{p}: no map YAML files in this folder")
            out.extend(found)
        elif p.exists():
            out.append(p)
        else:
            raise CliError(f"{p}: no such map file or folder")
    return out
