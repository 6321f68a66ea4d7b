"""`hexplore bench latency` and its committed scene (runtime/bench/scene, package data).

The committed scene is checked for what the bench promises about it (800 x 800, collision-free trajectory, about
half explored with >= 3,000 frontier cells, reproducible from the dev map); the command is run end to end on a
small scene built here, through the real CLI and the outside checker, so the JSON keys are the ones it reads.
No timing figure is asserted (speed is the bench's output, not a test's).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import stat
import subprocess
import sys
from contextlib import ExitStack
from pathlib import Path

import cv2
import numpy as np
import pytest

from conftest import FIXTURES, REPO, assert_clean_error, run_cli
from runtime.bench import latency as bl
from runtime.mapping.mapio import FREE, OCCUPIED, save_map
from runtime.robot import RobotGeometry

SCENE = REPO / "runtime" / "bench" / "scene"
DEV_MAPS = REPO.parent / "shared" / "maps" / "dev"
CHECKER = REPO.parent / "shared" / "tools" / "check_latency.py"
TARGETS = ("map_update_ms_p99<=3", "rescue_ms_p99<=10", "rescue_ms_p50/explore_lite_ms_p50<=0.3",
           "astar_ms_p99<=50", "dwa_ms_p99<=5")


@pytest.fixture(scope="module")
def scene():
    return bl.load_scene(SCENE)


@pytest.fixture(scope="module")
def drive(scene):
    """The committed drive, simulated and mapped once for the module: (revolutions, final snapshot)."""
    revs = bl.revolutions(scene)
    return revs, bl.final_snapshot(revs, bl.odometry(scene), bl.runtime_geometry(scene))


# ------------------------------------------------------------------------------------------- the committed scene
def test_scene_is_800_by_800_at_5_cm_with_one_free_component(scene):
    truth = scene.world.truth
    assert (truth.height, truth.width, truth.resolution_m) == (800, 800, 0.05)
    free = (truth.tri == FREE).astype(np.uint8)
    n_labels, _ = cv2.connectedComponents(free, connectivity=4)
    assert n_labels == 2                                        # background + one free component
    assert free.sum() > 250_000                                 # the open-plan floor, not a crop of it
    geometry = bl.runtime_geometry(scene)
    assert (geometry.height, geometry.width) == (800, 800)
    # the runtime grid's cell of the start (odom origin) is the truth's cell of the start
    row, col = truth.cell_of(*scene.world.start[:2])
    assert geometry.cell_of(0.0, 0.0) == (truth.height - 1 - row, col)


def test_trajectory_is_collision_free_and_within_the_robots_limits(scene):
    traj = scene.trajectory
    assert not any(scene.world.collides(x, y, yaw) for _, x, y, yaw in traj)
    dt = np.diff(traj[:, 0])
    speed = np.hypot(np.diff(traj[:, 1]), np.diff(traj[:, 2])) / dt
    turn = np.abs(np.diff(np.unwrap(traj[:, 3]))) / dt
    robot = RobotGeometry()
    assert speed.max() <= robot.max_v_mps + 1e-3 and turn.max() <= robot.max_omega_radps + 1e-3
    assert speed.max() > 0.5 and turn.max() > 0.5                  # it drives and turns
    path_m = float((speed * dt).sum())
    assert 40.0 < path_m < 70.0


def test_drive_leaves_the_grid_about_half_explored_with_3000_frontier_cells(scene, drive):
    revs, snapshot = drive
    duration = scene.trajectory[-1, 0] - scene.trajectory[0, 0]
    assert abs(len(revs) - 10.0 * duration) <= 3                # 10 Hz, the partial first one dropped
    assert 0.4 <= bl.explored_fraction(snapshot, scene.world) <= 0.6
    assert bl.frontier_cell_count(snapshot) >= 3000
    assert snapshot.tri.shape == (800, 800)                      # the grid never grew past the truth


def test_mapped_walls_are_truth_walls(scene, drive):
    _, snapshot = drive
    truth_occupied = np.flipud(scene.world.truth.tri == OCCUPIED).astype(np.uint8)
    near_wall = cv2.dilate(truth_occupied, np.ones((5, 5), np.uint8)).astype(bool)   # within 2 cells (noise)
    mapped = snapshot.tri == OCCUPIED
    assert mapped.sum() > 2000
    assert (mapped & ~near_wall).sum() <= 0.01 * mapped.sum()


def test_timed_revolutions_come_from_the_lidar_front_end(scene, drive):
    revs, _ = drive
    timed = revs[-scene.config.timed_revolutions:]
    t0, t1 = scene.trajectory[0, 0], scene.trajectory[-1, 0]
    for rev in timed[::50]:
        pts = rev.points
        assert len(pts.x_m) > 10_000                              # 16 lasers x ~1,800 firings, minus the floor
        assert t0 <= rev.start_s < rev.end_s <= t1 + 0.01
        assert 0.09 < rev.end_s - rev.start_s < 0.11              # one 600 rpm sweep
        assert float(np.hypot(pts.x_m, pts.y_m).min()) > 0.3     # the self filter removed the robot


@pytest.mark.skipif(not DEV_MAPS.is_dir(), reason="the development maps (../shared/maps/dev) are not here")
def test_make_scene_reproduces_the_committed_files(tmp_path):
    sys.path.insert(0, str(SCENE))
    try:
        import make_scene
    finally:
        sys.path.remove(str(SCENE))
    make_scene.main(["--dev-maps", str(DEV_MAPS), "--out", str(tmp_path)])
    for name in ("truth.yaml", "truth.png", "trajectory.csv"):
        assert (tmp_path / name).read_bytes() == (SCENE / name).read_bytes(), name


def test_pinning_puts_every_pool_on_one_thread_and_restores_opencv():
    before = cv2.getNumThreads()
    with ExitStack() as stack:
        bl.pin_one_thread(stack)
        assert bl.threads_in_use() == 1
    assert cv2.getNumThreads() == before


# ------------------------------------------------------------------------------------------- the command
def small_scene(directory: Path) -> Path:
    """A 10 x 8 m room with two boxes; 4 s driving east at 0.5 m/s; the last 10 revolutions timed."""
    tri = np.full((160, 200), FREE, dtype=np.uint8)                 # image rows: row 0 is the top
    tri[:20, :] = tri[-20:, :] = tri[:, :20] = tri[:, -20:] = OCCUPIED
    tri[60:76, 120:136] = OCCUPIED
    tri[100:110, 60:70] = OCCUPIED
    start = (2.0, 4.0)
    save_map(directory / "truth.yaml", tri, 0.05, extra={"start": [start[0], start[1], 0.0]})
    t = np.arange(0.0, 4.0 + 1e-9, 0.02)
    rows = np.column_stack([t, start[0] + 0.5 * t, np.full_like(t, start[1]), np.zeros_like(t)])
    np.savetxt(directory / "trajectory.csv", rows, fmt="%.4f", delimiter=",", header="t,x,y,yaw", comments="")
    (directory / "scene.toml").write_text('seed = 3\ntimed_revolutions = 10\n')
    return directory


def test_command_through_the_outside_checker_writes_one_flat_json(tmp_path):
    """check_latency.py runs ``HEXPLORE bench latency --json OUT``; a wrapper points it at the small scene and
    keeps a copy of OUT, so the checker's key names and the figures are both checked from one run."""
    if not CHECKER.is_file():
        pytest.skip("../shared/tools/check_latency.py is not here")
    scene_dir = small_scene(tmp_path / "scene")
    kept = tmp_path / "kept.json"
    wrapper = tmp_path / "hexplore"
    wrapper.write_text(f'#!/bin/sh\n"{sys.executable}" -m runtime.cli "$@" --reps 7 --scene "{scene_dir}" '
                       f'> "{tmp_path}/stdout.txt" || exit $?\ncp "$4" "{kept}"\n')
    wrapper.chmod(wrapper.stat().st_mode | stat.S_IEXEC)
    lax = [rule.split("<=")[0] + "<=1e9" for rule in TARGETS]
    proc = subprocess.run([sys.executable, str(CHECKER), str(wrapper), *lax], capture_output=True, text=True,
                          cwd=REPO, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "short" not in proc.stdout
    for rule in TARGETS:
        assert rule.split("<=")[0] + "=" in proc.stdout
    fig = json.loads(kept.read_text())
    table = (tmp_path / "stdout.txt").read_text()
    for name in bl.STAGES:
        assert fig[f"{name}_n"] == 7
        assert 0.0 < fig[f"{name}_p50"] <= fig[f"{name}_p99"]
        assert name in table                                        # the readable table
    assert fig["threads"] == 1                                      # the re-run set the thread variables first
    assert isinstance(fig["machine"], str) and fig["machine"]
    assert fig["scene_timed_revolutions"] == 10 and fig["scene_revolutions"] >= 35
    assert fig["scene_frontier_cells"] > 0
    assert fig["full_known_cells_per_m"] > fig["semi_known_cells_per_m"] > 0    # full mapping clears open space
    assert 1.6 < fig["path_m"] <= 2.0                               # 0.5 m/s over the revolutions' 4 s
    numbers = {k: v for k, v in fig.items() if k != "machine"}
    assert all(isinstance(v, (int, float)) and math.isfinite(v) for v in numbers.values())


def test_a_bad_argument_and_a_broken_scene_are_one_line_errors(tmp_path):
    assert "--reps must be >= 1" in assert_clean_error(run_cli("bench", "latency", "--reps", "0"))
    scene_dir = small_scene(tmp_path)                # the child process reports it
    (scene_dir / "trajectory.csv").write_text("t,x,y,yaw\n0.0,2.0,oops,0.0\n")
    line = assert_clean_error(run_cli("bench", "latency", "--reps", "1", "--scene", str(scene_dir)))
    assert "trajectory.csv" in line and "t,x,y,yaw" in line


@pytest.mark.parametrize("args, says", [
    (["--scene", "/nonexistent/scene"], "not a bench scene"),
    (["--config", "/nonexistent/bench.toml"], "no such file"),
    (["--json", "/nonexistent/dir/out.json"], "no such directory"),
])
def test_bad_arguments_are_refused_before_the_run(args, says):
    parser = argparse.ArgumentParser()
    bl.add_arguments(parser)
    with pytest.raises(ValueError, match=says):
        bl.check_arguments(parser.parse_args(args), ValueError)


@pytest.mark.parametrize("breakage, says", [
    ("start", "start pose with yaw 0"),
    ("toml", "bogus"),
    ("backwards", "increasing t"),
])
def test_broken_scenes_are_refused(tmp_path, breakage, says):
    scene_dir = small_scene(tmp_path)
    rows = np.loadtxt(scene_dir / "trajectory.csv", delimiter=",", skiprows=1)
    if breakage == "start":
        rows[:, 3] = 0.5
    elif breakage == "backwards":
        rows[5, 0] = rows[4, 0]
    else:
        (scene_dir / "scene.toml").write_text("bogus = 1\n")
    np.savetxt(scene_dir / "trajectory.csv", rows, fmt="%.4f", delimiter=",", header="t,x,y,yaw", comments="")
    with pytest.raises(ValueError, match=says):
        bl.load_scene(scene_dir)


@pytest.mark.slow
def test_committed_scene_through_the_outside_checker():
    """The full bench as the lead runs it (~15-40 s on a shared 2-core machine); figures are reported, not held."""
    lax = [rule.split("<=")[0] + "<=1e9" for rule in TARGETS]
    proc = subprocess.run([sys.executable, str(CHECKER), str(Path(sys.executable).parent / "hexplore"), *lax],
                          capture_output=True, text=True, cwd=REPO, timeout=900, env=dict(os.environ))
    assert proc.returncode == 0, proc.stdout + proc.stderr
