"""``hexplore bench latency``: per-decision latency of the classical core on one committed scene.

One flat JSON object of numbers (``<name>_p50``, ``<name>_p99``, ``<name>_n``, milliseconds) for

- ``map_update_ms``: ``MapStage.step`` on one revolution of the simulated VLP-16 (projection, pose lookup, ray
  update, entropy, inflation, reachability, snapshot), its packets decoded through ``Vlp16FrontEnd`` beforehand;
- ``rescue_ms``: one frontier-rescue decision (morphology through goal choice), and ``explore_lite_ms``: the
  explore_lite baseline's decision on the same snapshot, interleaved call by call in the same run;
- ``astar_ms``: A* across the scene; ``dwa_ms``: one DWA cycle at poses along that path;

- ``decision_ms``: the learned explorers' DQN side of a decision (observation -> ONNX -> the 81 actions'
  validity -> a valid goal; the rescue excluded), ``policy_onnx_ms``: the ONNX run alone, ``validity_ms`` and
  ``observation_ms`` alone (runtime/policy/bench.py), CPU provider, one thread; the model is ``--model`` or the
  config's (default ``runtime/models/hexplore_dqn.onnx``): without a usable one the two model figures are left
  out and ``policy_model`` says why;

plus ``machine``, ``threads``, the scene's frontier cells and explored fraction, and the information gain of full
vs semi mapping along the same trajectory (``full_known_cells_per_m``, ``semi_known_cells_per_m``).

The scene (default ``runtime/bench/scene``, see its SOURCE.md) is a ground truth, a trajectory and
``scene.toml``. Revolutions are regenerated from the truth by the seeded simulator (no recording is committed);
the last ``timed_revolutions`` of the drive are the timed map updates (cycled when ``--reps`` is larger), and the
grid after the whole drive, about half explored, is the snapshot every decision is timed on.

Every library runs on one thread: the command re-runs itself as ``python -m runtime.bench.latency`` with the
OpenMP / BLAS / numba thread variables set before anything is imported, then pins OpenCV, numba and every
threadpoolctl pool to 1, and reports the largest pool it still finds as ``threads``. The wall clock is read only
by the timing helpers, never inside a stage. The command exits 0 whatever the figures.
"""
from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path

import cv2
import numba
import numpy as np
from threadpoolctl import threadpool_info, threadpool_limits

from drivers.vlp16.pipeline import Vlp16FrontEnd
from drivers.vlp16.sources import Packet
from runtime.cli import CliError, json_dumps
from runtime.config import load
from runtime.bench.control import bench_dwa
from runtime.bench.explore import bench_decisions, frontier_cell_count
from runtime.explore.config import ExploreConfig, load_explore_config
from runtime.bench.mapping import MapBenchScene, bench_map_update, full_pose_buffer, information_gain
from runtime.mapping.snapshot import FREE, GridGeometry, MapSnapshot
from runtime.mapping.stage import MapStage
from runtime.messages import Pose2D, Revolution
from runtime.bench.planning import bench_astar
from runtime.planning.failures import PlanningFailure

from drivers.sim.sim_config import SimSensorConfig
from drivers.sim.vlp16 import SimVlp16
from drivers.sim.world import PoseHistory, World

THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS",
               "NUMBA_NUM_THREADS", "VECLIB_MAXIMUM_THREADS")
DEFAULT_SCENE = Path(__file__).resolve().parent / "scene"          # package data (see its SOURCE.md)
DEFAULT_CONFIG = None        # the explorers' defaults = configs/bench.toml's values; --config FILE to change them
STAGES = ("map_update_ms", "rescue_ms", "explore_lite_ms", "astar_ms", "dwa_ms")
POLICY_STAGES = ("decision_ms", "policy_onnx_ms", "validity_ms", "observation_ms")
TARGETS = {"map_update_ms": "p99 <= 3", "rescue_ms": "p99 <= 10; p50 <= 0.3 x explore_lite",
           "explore_lite_ms": "(the peer)", "astar_ms": "p99 <= 50", "dwa_ms": "p99 <= 5",
           "decision_ms": "p99 <= 1 (rescue excluded)", "policy_onnx_ms": "(part of decision)",
           "validity_ms": "(part of decision)", "observation_ms": "(part of decision)"}
CHUNK_S = 1.0                    # simulated seconds of packets per simulator call (bounded memory)


# ------------------------------------------------------------------------------------------------ the command
def register_bench_latency(commands) -> None:
    p = commands.command("bench", "latency", "latency of map update, rescue, explore_lite, A* and DWA on the "
                         "committed bench scene, every library on one thread", _command,
                         group_help="benchmarks (print numbers)")
    add_arguments(p)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", metavar="OUT.json", type=Path, help="also write the figures as one JSON object")
    p.add_argument("--reps", type=int, default=200, help="timed repetitions per stage, after warm-up (default 200)")
    p.add_argument("--scene", type=Path, default=DEFAULT_SCENE, metavar="DIR",
                   help="scene directory holding scene.toml (default: the committed bench scene)")
    p.add_argument("--config", type=Path, default=DEFAULT_CONFIG, metavar="FILE",
                   help="TOML with the [explore.*] tables (default: the built-in values, which configs/bench.toml "
                        "spells out)")
    p.add_argument("--model", type=Path, metavar="FILE.onnx",
                   help="the DQN model timed as decision_ms / policy_onnx_ms (default: the config's, i.e. "
                        "runtime/models/hexplore_dqn.onnx)")


def _command(args) -> int:
    """Re-run in a fresh interpreter whose thread variables are set before numpy, OpenCV or numba load."""
    check_arguments(args, CliError)
    env = dict(os.environ, **{k: "1" for k in THREAD_VARS})
    argv = [sys.executable, "-m", "runtime.bench.latency", "--reps", str(args.reps), "--scene", str(args.scene)]
    if args.config is not None:
        argv += ["--config", str(args.config)]
    if args.json is not None:
        argv += ["--json", str(args.json)]
    if args.model is not None:
        argv += ["--model", str(args.model.resolve())]
    return subprocess.run(argv, env=env).returncode


def check_arguments(args, error: type[Exception]) -> None:
    if args.reps < 1:
        raise error(f"--reps must be >= 1 (got {args.reps})")
    if not (args.scene / "scene.toml").is_file():
        raise error(f"{args.scene}: not a bench scene (no scene.toml)")
    if args.config is not None and not args.config.is_file():
        raise error(f"{args.config}: no such file")
    if args.json is not None and not args.json.resolve().parent.is_dir():
        raise error(f"{args.json.parent}: no such directory")


def main(argv: list[str] | None = None) -> int:
    """The child process (``python -m runtime.bench.latency``, same arguments)."""
    parser = argparse.ArgumentParser(prog="hexplore bench latency")
    add_arguments(parser)
    args = parser.parse_args(argv)
    try:
        check_arguments(args, ValueError)
        figures = run(args.scene, args.reps, (ExploreConfig() if args.config is None else load_explore_config(args.config)),
                      model=str(args.model) if args.model is not None else None)
    except (ValueError, OSError, PlanningFailure) as exc:     # ConfigError, MapFileError are ValueErrors
        print(f"hexplore: error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 1
    except Exception as exc:  # a bug: one line unless asked for the traceback, as runtime.cli does
        if os.environ.get("HEXPLORE_DEBUG"):
            raise
        print(f"hexplore: internal error: {type(exc).__name__}: {' '.join(str(exc).split())} "
              f"(HEXPLORE_DEBUG=1 shows the traceback)", file=sys.stderr)
        return 2
    print(format_table(figures))
    figures.pop("policy_model", None)              # a sentence for the table; the JSON holds numbers (and machine)
    if args.json is not None:
        args.json.write_text(json_dumps(figures, indent=1) + "\n")
    return 0


# ------------------------------------------------------------------------------------------------ the scene
@dataclass(frozen=True)
class SceneConfig:
    """``scene.toml``: what a bench scene is made of (paths relative to its directory)."""
    truth: str = "truth.yaml"                # ground truth, map_server YAML + PNG with the start pose
    trajectory: str = "trajectory.csv"       # t,x,y,yaw in the map frame; also the odometry samples (no slip)
    seed: int = 0                            # the simulated VLP-16's range noise
    timed_revolutions: int = 200             # the last this-many revolutions of the drive are timed

    def __post_init__(self) -> None:
        if self.timed_revolutions < 1:
            raise ValueError(f"timed_revolutions must be >= 1 (got {self.timed_revolutions})")


@dataclass(frozen=True)
class Scene:
    directory: Path
    config: SceneConfig
    world: World
    trajectory: np.ndarray        # (N, 4) float64 t, x, y, yaw (map frame)


def load_scene(directory: Path) -> Scene:
    config = load(directory / "scene.toml", SceneConfig)
    world = World.from_yaml(directory / config.truth)
    path = directory / config.trajectory
    try:
        traj = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    except ValueError as exc:
        raise ValueError(f"{path}: not a t,x,y,yaw CSV ({exc})") from None
    if traj.shape[1] != 4 or len(traj) < 2 or not np.all(np.isfinite(traj)) or not np.all(np.diff(traj[:, 0]) > 0):
        raise ValueError(f"{path}: need >= 2 rows of finite t,x,y,yaw with increasing t")
    if np.hypot(*(traj[0, 1:3] - world.start[:2])) > 1e-3 or abs(traj[0, 3]) > 1e-9 or abs(world.start[2]) > 1e-9:
        raise ValueError(f"{path}: must start at the truth's start pose with yaw 0 (odom then shares its grid)")
    return Scene(directory, config, world, traj)


def runtime_geometry(scene: Scene) -> GridGeometry:
    """The runtime grid in odom (the start pose, yaw 0) laid exactly over the truth's cells, so it never grows."""
    truth = scene.world.truth
    sx, sy = scene.world.start[:2]
    return GridGeometry(truth.resolution_m, truth.origin[0] - sx, truth.origin[1] - sy, truth.height, truth.width)


def odometry(scene: Scene) -> list[Pose2D]:
    """The trajectory in odom (wheel odometry without slip), one Pose2D per row."""
    sx, sy = scene.world.start[:2]
    return [Pose2D(float(t), float(x - sx), float(y - sy), float(yaw)) for t, x, y, yaw in scene.trajectory]


def revolutions(scene: Scene) -> list[Revolution]:
    """Every complete revolution the simulated VLP-16 sends along the trajectory, as the driver's front end
    decodes them (real 1206-byte packets -> base_link points with per-point host times)."""
    traj = scene.trajectory
    history = PoseHistory(float(traj[0, 0]), tuple(traj[0, 1:]), keep=len(traj) + 1)
    for row in traj[1:]:
        history.append(float(row[0]), tuple(row[1:]))
    sensor = SimVlp16.from_world(scene.world, SimSensorConfig(), np.random.default_rng(scene.config.seed),
                                 t0_s=float(traj[0, 0]))
    front = Vlp16FrontEnd()
    port = front.config.data_port
    out: list[Revolution] = []
    t, t_end = float(traj[0, 0]), float(traj[-1, 0])
    while t < t_end:
        t = min(t + CHUNK_S, t_end)
        batch = sensor.packets_until(t, history)
        out += front.step([Packet(float(s), p, port) for s, p in zip(batch.send_s, batch.payloads())])
    return [r for r in out if not r.partial_start]


def final_snapshot(revs: list[Revolution], odo: list[Pose2D], geometry: GridGeometry) -> MapSnapshot:
    """The map after the whole drive: the scene every decision is timed on."""
    stage = MapStage(geometry=geometry)
    poses = full_pose_buffer(odo)
    snapshot = None
    for rev in revs:
        snapshot = stage.step(rev, poses, rev.stamp_s).snapshot
    if snapshot is None or sum(stage.skipped.values()):
        raise ValueError(f"the scene's revolutions did not all map (skipped: {dict(stage.skipped)})")
    return snapshot


def explored_fraction(snapshot: MapSnapshot, world: World) -> float:
    """Share of the truth's free cells that the runtime grid knows as free (the grids share cells)."""
    truth_free = np.flipud(world.truth.tri == FREE)
    return float((truth_free & (snapshot.tri == FREE)).sum() / max(1, int(truth_free.sum())))


# ------------------------------------------------------------------------------------------------ the benches
def pin_one_thread(stack: ExitStack) -> None:
    """OpenCV, numba and every threadpoolctl pool loaded so far (OpenMP, OpenBLAS) on one thread, until
    ``stack`` closes. Call again after something may have loaded another pool."""
    stack.callback(cv2.setNumThreads, cv2.getNumThreads())
    stack.callback(numba.set_num_threads, numba.get_num_threads())
    cv2.setNumThreads(1)
    numba.set_num_threads(1)
    stack.enter_context(threadpool_limits(limits=1))


def threads_in_use() -> int:
    """The largest thread count any library would use now (1 when pinned)."""
    pools = [int(info.get("num_threads", 1)) for info in threadpool_info()]
    return max([cv2.getNumThreads(), numba.get_num_threads(), *pools])


def percentiles(name: str, ms) -> dict:
    ms = np.asarray(ms, dtype=np.float64)
    return {f"{name}_p50": float(np.percentile(ms, 50)), f"{name}_p99": float(np.percentile(ms, 99)),
            f"{name}_n": int(ms.size)}


def machine() -> str:
    model = platform.processor() or platform.machine()
    try:
        model = next(line.split(":", 1)[1].strip() for line in Path("/proc/cpuinfo").read_text().splitlines()
                     if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    return (f"{model}, {os.cpu_count()} cpus, {platform.system()} {platform.machine()}, "
            f"Python {platform.python_version()}")


def run(scene_dir: Path, reps: int, explore: ExploreConfig | None = None, model: str | None = None) -> dict:
    """Every figure of the bench, as one flat dict."""
    with ExitStack() as stack:
        pin_one_thread(stack)
        scene = load_scene(scene_dir)
        revs, odo, geometry = revolutions(scene), odometry(scene), runtime_geometry(scene)
        pin_one_thread(stack)              # again: building the scene may have loaded another pool (scipy's BLAS)
        timed = min(scene.config.timed_revolutions, len(revs))
        fig: dict = {"machine": machine(), "threads": threads_in_use(), "reps": reps}
        fig |= percentiles("map_update_ms", bench_map_update(MapBenchScene(revs, odo, geometry,
                                                                          prefill=len(revs) - timed), reps))
        snapshot = final_snapshot(revs, odo, geometry)
        decisions = bench_decisions(snapshot, reps, config=explore, interleave=True)
        fig |= percentiles("rescue_ms", decisions["rescue_ms"])
        fig |= percentiles("explore_lite_ms", decisions["explore_lite_ms"])
        fig |= percentiles("astar_ms", bench_astar(snapshot, reps))
        fig |= percentiles("dwa_ms", bench_dwa(snapshot, reps))
        fig |= policy_figures(snapshot, reps, explore, model)
        fig["threads"] = max(fig["threads"], threads_in_use())
    fig |= {"scene_frontier_cells": frontier_cell_count(snapshot),
            "scene_explored_fraction": explored_fraction(snapshot, scene.world),
            "scene_revolutions": len(revs), "scene_timed_revolutions": timed, "scene_cells": int(snapshot.tri.size)}
    gain = information_gain(revs, odo, geometry=geometry)
    fig |= {k: float(gain[k]) for k in ("full_known_cells_per_m", "semi_known_cells_per_m", "full_over_semi",
                                          "full_known_cells", "semi_known_cells", "path_m")}
    return fig


def policy_figures(snapshot: MapSnapshot, reps: int, explore: ExploreConfig | None, model: str | None) -> dict:
    """decision_ms / policy_onnx_ms (when the model is usable), validity_ms and observation_ms."""
    from runtime.bench.policy import bench_policy, bench_validity
    from runtime.policy.model_meta import ModelRefused
    fig: dict = {}
    for name, ms in bench_validity(snapshot, reps, config=explore).items():
        fig |= percentiles(name, ms)
    try:
        timed = bench_policy(snapshot, reps, config=explore, model_path=model)
    except ModelRefused as exc:
        fig["policy_model"] = f"not timed: {' '.join(str(exc).split())}"     # (the table's, not the JSON's)
        return fig
    for name, ms in timed.items():
        fig |= percentiles(name, ms)
    return fig


def format_table(fig: dict) -> str:
    rows = [f"hexplore bench latency ({fig['machine']}; threads={fig['threads']}, reps={fig['reps']})",
            f"{'stage':<16}{'p50 ms':>9}{'p99 ms':>9}{'n':>6}   target"]
    for name in STAGES:
        rows.append(f"{name:<16}{fig[name + '_p50']:>9.3f}{fig[name + '_p99']:>9.3f}{fig[name + '_n']:>6}   "
                    f"{TARGETS[name]}")
    for name in POLICY_STAGES:
        if name + "_n" in fig:
            rows.append(f"{name:<16}{fig[name + '_p50']:>9.3f}{fig[name + '_p99']:>9.3f}{fig[name + '_n']:>6}   "
                        f"{TARGETS[name]}")
    if "policy_model" in fig:
        rows.append(f"decision_ms / policy_onnx_ms {fig['policy_model']}")
    ratio = fig["rescue_ms_p50"] / fig["explore_lite_ms_p50"] if fig["explore_lite_ms_p50"] > 0 else float("inf")
    rows.append(f"rescue_ms_p50 / explore_lite_ms_p50 = {ratio:.3f}   (target <= 0.3)")
    rows.append(f"scene: {fig['scene_cells']} cells, {fig['scene_frontier_cells']} frontier cells, "
                f"{100 * fig['scene_explored_fraction']:.0f}% of the truth's free cells known after "
                f"{fig['scene_revolutions']} revolutions ({fig['scene_timed_revolutions']} timed)")
    rows.append(f"information gain along {fig['path_m']:.1f} m: full {fig['full_known_cells_per_m']:.0f}, "
                f"semi {fig['semi_known_cells_per_m']:.0f} known cells/m (full/semi x{fig['full_over_semi']:.2f})")
    return "\n".join(rows)


if __name__ == "__main__":
    sys.exit(main())
