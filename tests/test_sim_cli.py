"""The simulator's closed loop through its CLI: files match the contract, figures recompute from them, a seed
reproduces a run, recordings decode, and bad requests fail in one line."""
from __future__ import annotations

import csv
import json
import re
import subprocess
import sys

import cv2
import numpy as np
import pytest

from runtime.mapping.mapio import FREE, OCCUPIED, UNKNOWN, load_map
from tests.conftest import REPO, assert_clean_error

DEMO = REPO / "drivers" / "sim" / "maps" / "dm_train_img_1605_c10.yaml"
SUMMARY_KEYS = {"map", "explorer", "coverage", "observable_fraction", "path_length_m", "distance_to_target_m",
                "false_free_fraction", "decisions", "rescues", "collisions", "decision_ms_p50", "decision_ms_p99",
                "termination", "sim_s", "wall_s", "mode", "sensor", "localization", "model_sha256"}


def _recompute(run_dir, truth_yaml):
    truth = load_map(truth_yaml)
    png = cv2.imread(str(run_dir / "map.png"), cv2.IMREAD_UNCHANGED)
    free = truth.tri == FREE
    rows = list(csv.DictReader(open(run_dir / "trajectory.csv")))
    xy = np.array([[float(r["x"]), float(r["y"])] for r in rows])
    return truth, png, free, rows, xy


def test_sim_out_files_follow_the_contract(cli, tmp_path):
    out = tmp_path / "run"
    proc = cli("sim", "--map", str(DEMO), "--sensor", "scan2d", "--max-sim-s", "20", "--seed", "3", "--out", str(out))
    assert proc.returncode == 0, proc.stderr[-800:]
    s = json.loads((out / "summary.json").read_text())
    assert SUMMARY_KEYS <= set(s)
    truth, png, free, rows, xy = _recompute(out, DEMO)
    assert png.dtype == np.uint8 and png.shape == truth.tri.shape
    assert set(np.unique(png)) <= {OCCUPIED, UNKNOWN, FREE}
    assert s["coverage"] == pytest.approx(np.sum((png == FREE) & free) / free.sum(), abs=1e-5)
    assert s["false_free_fraction"] == pytest.approx(np.sum((png == FREE) & ~free) / max(1, np.sum(png == FREE)),
                                                     abs=1e-5)
    assert s["false_free_fraction"] <= 0.03
    assert s["path_length_m"] == pytest.approx(np.sum(np.hypot(*np.diff(xy, axis=0).T)), abs=0.01)
    t = np.array([float(r["t"]) for r in rows])
    assert list(rows[0]) == ["t", "x", "y", "yaw"] and np.all(np.diff(t) <= 0.1 + 1e-6)    # >= 10 Hz
    assert s["coverage"] > 0.2 and s["mode"] == "lockstep" and s["sensor"] == "scan2d"
    assert 0.9 <= s["observable_fraction"] <= 1.0
    files = {p.name for p in out.iterdir()}
    assert files == {"map.png", "trajectory.csv", "summary.json", "map.yaml", "map_runtime.png", "trajectory.png",
                     "coverage_curve.json"}                     # the same set as a bench explore run
    runtime_map = load_map(out / "map.yaml")             # the runtime's own map reads back as a map_server map
    assert np.sum(runtime_map.tri == FREE) > 0.2 * free.sum()
    drift_cm = float(proc.stdout.split("odometry drift ")[1].split(" cm")[0])   # reported with odometry
    assert drift_cm == pytest.approx(s["details"]["odometry_drift_m"] * 100, abs=0.06) and drift_cm < 5.0


def test_lockstep_run_is_deterministic_for_a_seed(tmp_path):
    from drivers.sim.harness.lockstep import LockstepSim, RunSpec
    from drivers.sim.sim_config import SimSensorConfig
    from runtime.settings import Settings

    def run(seed):
        spec = RunSpec(map_yaml=DEMO, explorer="frontier", seed=seed, max_sim_s=6.0)
        r = LockstepSim(spec, Settings(), SimSensorConfig(sensor="packets")).run()
        return r.trajectory, r.runtime.autonomy.map.grid.logodds.copy()

    a_traj, a_grid = run(5)
    b_traj, b_grid = run(5)
    assert np.array_equal(a_traj, b_traj) and np.array_equal(a_grid, b_grid)
    moved = np.hypot(*(a_traj[-1, 1:3] - a_traj[0, 1:3]))
    assert moved > 0.2                                    # the robot actually drove
    c_traj, c_grid = run(6)
    assert not np.array_equal(a_grid, c_grid)             # a different seed, different noise


def test_record_writes_decodable_pcap_and_can_log(cli, tmp_path):
    rec = tmp_path / "rec"
    proc = cli("sim", "--map", str(DEMO), "--max-sim-s", "3", "--record", str(rec))
    assert proc.returncode == 0, proc.stderr[-800:]
    meta = json.loads((rec / "meta.json").read_text())
    assert meta["map"].endswith("dm_train_img_1605_c10.yaml") and meta["seed"] == 0 and "config" in meta
    info = cli("lidar", "info", str(rec / "lidar.pcap"), "--json")
    assert info.returncode == 0, info.stderr
    summary = json.loads(info.stdout)
    data = summary["packets"]["data"]
    assert 2000 <= data <= 2400                            # ~754 packets/s for 3 s
    dec = cli("can", "decode", str(rec / "can.log"))
    assert dec.returncode == 0, dec.stderr[-400:]
    frames = [json.loads(line) for line in dec.stdout.splitlines() if line.startswith("{")]
    seen = {(f["name"], f["dir"]) for f in frames if "name" in f}
    assert {("ControlModeCommand", "tx"), ("MotionCommand", "tx"), ("SystemState", "rx"), ("MotionState", "rx"),
            ("Odometry", "rx")} <= seen
    t = [f["t"] for f in frames]
    assert min(t) >= 1_765_600_000.0 and max(t) - min(t) == pytest.approx(3.0, abs=0.1)


def test_unknown_explorer_fails_in_one_line(cli):
    line = assert_clean_error(cli("sim", "--map", str(DEMO), "--explorer", "hybrid-v9"))   # (hybrid exists now)
    assert "hybrid-v9" in line and "known:" in line
    line = assert_clean_error(cli("sim", "--map", str(REPO / "nope.yaml")))
    assert "nope.yaml" in line
    assert_clean_error(cli("bench", "explore", "--maps", str(DEMO), "--explorer", "nosuch", "--out", "/tmp/x"))


def test_runtime_never_imports_the_simulator():
    """The robot's code (runtime/, except runtime/bench/: the benchmarks drive the simulator) never imports the
    simulator; nothing in runtime/ imports torch."""
    import ast
    offenders = []
    for path in (REPO / "runtime").rglob("*.py"):
        bench = path.relative_to(REPO).parts[:2] == ("runtime", "bench")
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            elif isinstance(node, ast.Constant) and isinstance(node.value, str):
                if re.fullmatch(r"(drivers\.sim|torch)[\w.:]*", node.value):   # importlib-style module strings
                    names = [node.value]
            offenders += [f"{path.relative_to(REPO)}: {n}" for n in names
                          if n.startswith("torch") or not bench and (
                              n == "drivers.sim" or n.startswith(("drivers.sim.", "drivers.sim:")))]
    assert offenders == []


def test_the_robot_process_loads_neither_the_simulator_nor_torch():
    """What ``hexplore run`` and ``hexplore replay`` import, in a fresh interpreter."""
    code = ("import sys, runtime.robot_run, runtime.live, runtime.run_report, runtime.replay, runtime.warmup; "
            "print(sorted(m for m in sys.modules if m.startswith(('drivers.sim', 'torch'))))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "[]"


def test_runtime_holds_no_ground_truth():
    """Walk everything reachable from the lock-step run's Runtime: no World, no truth MapFile, no truth array."""
    import gc
    from drivers.sim.harness.lockstep import LockstepSim, RunSpec
    from drivers.sim.sim_config import SimSensorConfig
    from drivers.sim.world import World
    from runtime.mapping.mapio import MapFile
    from runtime.settings import Settings

    sim = LockstepSim(RunSpec(map_yaml=DEMO, max_sim_s=1.0), Settings(), SimSensorConfig(sensor="scan2d"))
    sim.run()
    truth_ids = {id(sim.world), id(sim.world.truth), id(sim.world.truth.tri), id(sim.world.blocked)}
    seen, stack, bad = set(), [sim.runtime], []
    while stack:
        obj = stack.pop()
        if id(obj) in seen or isinstance(obj, type) or type(obj).__module__ in ("builtins",) and callable(obj):
            continue
        seen.add(id(obj))
        if isinstance(obj, (World, MapFile)) or id(obj) in truth_ids:
            bad.append(type(obj).__name__)
        if getattr(type(obj), "__module__", "").startswith(("numpy", "numba", "can.", "cv2")):
            continue
        stack.extend(gc.get_referents(obj))
    assert bad == []
    assert len(seen) > 100          # the walk reached deep into the runtime
