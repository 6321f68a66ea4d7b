"""Simulator and benchmark commands, plugged into the CLI through the ``hexplore.commands`` entry point so that
``runtime/`` never imports ``drivers.sim``:

- ``hexplore sim --map MAP.yaml ...``: one closed-loop run (lock-step or realtime), optional --out / --record;
- ``hexplore sim devices --map MAP.yaml ...``: the simulated devices alone, for a runtime in another process;
- ``hexplore bench explore --maps PATH... --explorer NAME ... --out DIR``: every explorer on every map;
- ``hexplore demo``: the simulator explores the bundled map and writes the map picture.

Registration imports nothing heavy (``hexplore --help`` stays fast): the handlers import the simulator, and the
commands whose modules import numpy / OpenCV / numba at their top (``sim devices``, ``bench sim``, ``bench latency``,
``maps import``) are declared lazily, by their own modules, when they are used.

A realtime run that did not keep up with ``--speed`` (control cycles per sim second below half the nominal rate)
exits 1 after writing its files; SIGTERM ends ``hexplore sim`` as Ctrl-C does (the devices process is ended, the
temporary folder removed) and exits 143.
"""
from __future__ import annotations

import argparse
import logging
import signal
from pathlib import Path

from runtime.cli import (CliError, fraction, json_dumps, lazy_subparser, non_negative_float, positive_float,
                         positive_int, seed)

MODES = ("lockstep", "realtime")          # runs.MODES / runs.SENSORS (kept here so that --help imports no numpy)
SENSORS = ("packets", "scan2d")
DEMO_MAP = Path(__file__).resolve().parents[1] / "maps" / "dm_train_img_1605_c10.yaml"     # drivers/sim/maps
KEEP_UP_FRACTION = 0.5                    # realtime: control cycles per sim second below this share of nominal fail


def register(commands) -> None:
    p = commands.top("sim", "run the runtime against the simulated robot on a map (ROS map_server YAML + PNG)",
                     _sim)
    _run_arguments(p)
    p.add_argument("--map", type=Path, metavar="MAP.yaml", help="ground-truth map (with a start pose)")
    p.add_argument("--explorer", default="hybrid", help="goal chooser (default: hybrid, the paper's DQN + rescue)")
    p.add_argument("--record", type=Path, metavar="DIR", help="write lidar.pcap, can.log and meta.json here")
    p.add_argument("--out", type=Path, metavar="DIR", help="write map.png, trajectory.csv, summary.json, ... here")
    sub = p.add_subparsers(dest="sim_command", metavar="[devices]", parser_class=type(p))
    lazy_subparser(sub, "devices", "the simulated VLP-16 (UDP) and Scout base (udp_multicast CAN) alone",
                   _declare_devices)

    b = commands.command("bench", "explore", "run explorers on maps and write the benchmark files", _bench_explore,
                         group_help="benchmarks")
    _run_arguments(b)
    b.add_argument("--maps", nargs="+", required=True, type=Path, metavar="PATH",
                   help="map YAML files or folders of them")
    b.add_argument("--explorer", action="append", required=True, metavar="NAME", help="repeat for several")
    b.add_argument("--out", required=True, type=Path, metavar="DIR")
    b.add_argument("--json", type=Path, metavar="FILE", help="all summaries as {rows, args}")
    b.add_argument("--jobs", type=positive_int, default=1, help="runs in parallel (processes; default 1)")
    b.add_argument("--resume", action="store_true",
                   help="reuse the runs already finished in --out (same options, config and model, else refused)")
    commands.lazy("bench", "latency", "latency of map update, rescue, explore_lite, A* and DWA on the committed "
                  "bench scene, every library on one thread", "runtime.bench.latency", "register_bench_latency",
                  group_help="benchmarks (print numbers)")
    commands.lazy("bench", "report", "the explorers' comparison from finished bench explore folders: paired path "
                  "ratios, decision times, DQN share, coverage pictures", "runtime.bench.explore_report",
                  "register_bench_report", group_help="benchmarks (print numbers)")
    commands.lazy("bench", "sim", "one whole lock-step run: sim seconds / wall seconds and the per-stage table",
                  "runtime.bench.sim_speed", "register_bench_sim", group_help="benchmarks (print numbers)")
    commands.lazy("maps", "import", "convert downloaded DungeonMaps PNGs / HouseExpo JSON plans into map YAML + PNG "
                  "with a start pose", "drivers.sim.maps_import", "register_maps", group_help="map data sets")

    demo = commands.top("demo", "explore the bundled map in the simulator and write the map picture", _demo)
    demo.add_argument("--out", type=Path, default=Path("out/demo"), metavar="DIR")
    demo.add_argument("--sensor", choices=SENSORS, default="packets")
    demo.add_argument("--explorer", default="hybrid", help="goal chooser (default: hybrid)")


def _declare_devices(d: argparse.ArgumentParser) -> None:
    from drivers.sim.devices import add_devices_arguments, run_devices
    add_devices_arguments(d)
    d.set_defaults(handler=run_devices)


def _run_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--mode", choices=MODES, default="lockstep")
    p.add_argument("--sensor", choices=SENSORS, default="packets")
    p.add_argument("--speed", type=positive_float, default=1.0,
                   help="realtime mode: run the devices' clock N x faster")
    p.add_argument("--seed", type=seed, default=0, help="noise seed, 0 .. 2^32-1 (default 0)")
    p.add_argument("--localization", choices=("odometry", "truth"), default="odometry")
    p.add_argument("--config", type=Path, metavar="FILE", help="TOML with runtime tables and [sim] (configs/sim.toml)")
    p.add_argument("--target", type=fraction, default=0.95, help="coverage whose distance is reported, in (0, 1]")
    p.add_argument("--max-distance", type=positive_float, default=1500.0, metavar="M",
                   help="travel budget (default 1500 m)")
    p.add_argument("--max-sim-s", type=positive_float, default=7200.0, metavar="S", help="sim-time budget")
    p.add_argument("--slip", type=_slip, default=0.0, help="simulated wheel scrub, in [0, 1) (0 = none)")
    p.add_argument("--model", type=Path, metavar="FILE.onnx",
                   help="the dqn / hybrid explorers' ONNX model (default: runtime/models/hexplore_dqn.onnx)")


def _slip(text: str) -> float:
    value = non_negative_float(text)
    if not value < 1.0:
        raise argparse.ArgumentTypeError(f"must be in [0, 1), got {text!r}")
    return value


def _spec(args, map_yaml: Path, explorer: str):
    from drivers.sim.harness.lockstep import RunSpec
    if args.speed <= 0 or args.max_distance <= 0 or args.max_sim_s <= 0 or not 0 < args.target <= 1:
        raise CliError("--speed, --max-distance and --max-sim-s must be > 0 and --target in (0, 1]")
    return RunSpec(map_yaml=map_yaml, explorer=explorer, seed=args.seed, localization=args.localization,
                   max_distance_m=args.max_distance, max_sim_s=args.max_sim_s, target=args.target, slip=args.slip)


def _check_map(path: Path) -> None:
    """A map the simulator can start on: readable, with a start pose inside it on a free cell."""
    from runtime.mapping.mapio import MapFileError, check_start, load_map
    try:
        m = load_map(path)
        if m.start is None:
            raise CliError(f"{path}: no start pose (add 'start: [x, y, theta]' to the YAML)")
        check_start(m, path)
    except MapFileError as exc:
        raise CliError(str(exc)) from None


def _sim(args) -> int:
    """SIGTERM becomes a KeyboardInterrupt, so the run's own clean-up (the devices process, the temporary folder)
    is Ctrl-C's; it then exits 143 (128 + SIGTERM) with one line."""
    terminated = False

    def on_sigterm(signum, frame):
        nonlocal terminated
        terminated = True
        raise KeyboardInterrupt
    previous = signal.signal(signal.SIGTERM, on_sigterm)
    try:
        return _run_sim(args)
    except KeyboardInterrupt:
        # the lock-step loop leaves its virtual buses to the garbage collector, whose "not properly shut down"
        # warnings would follow our one line; the process is ending, so they say nothing
        logging.getLogger("can").setLevel(logging.CRITICAL)
        if terminated:
            raise CliError("terminated (SIGTERM)", code=143) from None
        raise
    finally:
        signal.signal(signal.SIGTERM, previous)


def _run_sim(args) -> int:
    from drivers.sim.harness.runs import RunError, RunOptions, check_explorer, load_config, run_once, with_model, write_outputs
    if args.map is None:
        raise CliError("sim: --map MAP.yaml is required")
    _check_map(args.map)
    settings, sim = load_config(args.config)
    settings = with_model(settings, getattr(args, "model", None))
    spec = _spec(args, args.map, args.explorer)
    from runtime.mapping.mapio import MapFileError
    try:
        check_explorer(spec.explorer, settings)
        result = run_once(spec, settings, sim, RunOptions(args.mode, args.sensor, args.speed, args.record))
    except (RunError, MapFileError) as exc:    # (a start whose footprint overlaps a wall: found by the World)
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
    lag = kept_up(result, args.speed) if args.mode == "realtime" else None
    if lag is not None:
        raise CliError(f"{lag} ({line})")
    print(line)
    return 0


def kept_up(result, speed: float) -> str | None:
    """None when a realtime run kept up with ``--speed``; else the one line that says it did not: control cycles
    per sim second below ``KEEP_UP_FRACTION`` of the controller's rate (the rate keeper skips what it cannot run,
    so a run that fell behind looks normal otherwise; at worst the base never moved)."""
    figures = getattr(result, "realtime", None) or {}
    control_hz = figures.get("control_hz")
    nominal = 1.0 / result.settings.controller.control_period_s
    if control_hz is not None and control_hz < KEEP_UP_FRACTION * nominal:
        return (f"realtime run could not keep up at --speed {speed:g}: control ran at {control_hz:g} Hz of "
                f"{nominal:g} Hz (sim time); use a lower --speed")
    # control cycles are cheap while the robot has no goal yet (it may never get one at such a speed), so they can
    # pass; the 0x111 stream says it directly: the base wants one every 20 ms (sim time) and stops after 500 ms
    commands, sim_s = (figures.get("command_interval_sim_ms") or {}).get("n"), figures.get("sim_s")
    if commands is None or not sim_s:
        return None
    rate_hz = result.settings.base.command_rate_hz
    if commands / sim_s < KEEP_UP_FRACTION * rate_hz:
        return (f"realtime run could not keep up at --speed {speed:g}: {commands / sim_s:.3g} commands per sim "
                f"second to the base of {rate_hz:g}; use a lower --speed")
    return None


def _demo(args) -> int:
    ns = argparse.Namespace(map=DEMO_MAP, explorer=args.explorer, mode="lockstep", sensor=args.sensor, speed=1.0,
                            seed=0, localization="odometry", config=None, target=0.95, max_distance=300.0,
                            max_sim_s=900.0, slip=0.0, record=None, out=args.out, model=None)
    code = _sim(ns)
    print(f"map picture: {args.out / 'trajectory.png'} (runtime map over the truth, path in blue); "
          f"grid: {args.out / 'map.png'}")
    return code


def _bench_explore(args) -> int:
    from runtime.bench.explore_sweep import run_bench
    from drivers.sim.harness.runs import RunError, check_explorer, load_config, with_model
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
        args.json.write_text(json_dumps({"rows": rows, "args": serial}, indent=1) + "\n")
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
