"""``hexplore bench sim``: one lock-step run, its speed and per-stage table, consistent with themselves; the
compiled world collision test equals the numpy one."""
from __future__ import annotations

import json
import math

import numpy as np

from drivers.sim.world import World
from tests.conftest import REPO, assert_clean_error

DEMO = REPO / "drivers" / "sim" / "maps" / "dm_train_img_1605_c10.yaml"


def test_bench_sim_prints_the_speed_and_a_stage_table_that_adds_up(cli, tmp_path):
    out = tmp_path / "bench.json"
    proc = cli("bench", "sim", "--map", str(DEMO), "--sensor", "scan2d", "--max-sim-s", "6", "--seed", "2",
               "--json", str(out))
    assert proc.returncode == 0, proc.stderr[-800:]
    f = json.loads(out.read_text())
    assert f["sim_s"] >= 6.0 - 1e-6 and f["termination"] == "budget" and f["sensor"] == "scan2d"
    assert math.isclose(f["speed_x"], f["sim_s"] / f["wall_s"], rel_tol=0.01)
    assert math.isclose(f["cpu_speed_x"], f["sim_s"] / f["cpu_s"], rel_tol=0.01)
    stages = f["stages"]
    assert {"runtime.can", "runtime.map_and_decide", "runtime.control", "sim.base_and_world", "sim.sensor",
            "sim.coverage"} <= set(stages)
    ticks = round(f["sim_s"] / 0.02)
    assert stages["runtime.can"]["calls"] == stages["sim.sensor"]["calls"] == ticks          # one per 20 ms tick
    assert abs(stages["runtime.control"]["calls"] - f["sim_s"] * 20) <= 2                  # 20 Hz
    assert abs(stages["runtime.map_and_decide"]["calls"] - f["sim_s"] * 10) <= 2           # 10 Hz scans
    total = sum(r["total_s"] for r in stages.values())
    assert math.isclose(total, f["wall_s"], rel_tol=0.02, abs_tol=0.005)                   # the rows cover the run
    for r in stages.values():
        assert math.isclose(r["ms_per_sim_s"], 1e3 * r["total_s"] / f["sim_s"], rel_tol=0.01, abs_tol=0.01)
    first = proc.stdout.splitlines()[0]
    assert "x real time" in first and f"{f['sim_s']:.1f} s sim" in first
    assert any(line.startswith("runtime.control") for line in proc.stdout.splitlines())


def test_bench_sim_refuses_a_missing_map_in_one_line(cli, tmp_path):
    assert "no such map" in assert_clean_error(cli("bench", "sim", "--map", str(tmp_path / "none.yaml")))
    assert "explorer" in assert_clean_error(cli("bench", "sim", "--map", str(DEMO), "--explorer", "nope"))


def test_compiled_collision_test_equals_the_numpy_one():
    world = World.from_yaml(DEMO)
    rng = np.random.default_rng(7)
    free = np.argwhere(~world.blocked)
    res, g = world.grid.resolution_m, world.grid
    hits = 0
    for i in range(3000):
        iy, ix = free[rng.integers(len(free))]
        x, y = g.origin_x_m + (ix + rng.uniform(0, 1)) * res, g.origin_y_m + (iy + rng.uniform(0, 1)) * res
        if i % 3 == 0:                                   # on cell edges and centres: touching cases
            x, y = g.origin_x_m + (ix + 0.5 * rng.integers(0, 2)) * res, g.origin_y_m + iy * res
        yaw = [0.0, math.pi / 2, math.pi / 4, float(rng.uniform(-4, 4))][i % 4]
        got = world.collides(x, y, yaw)
        assert got == world.collides_reference(x, y, yaw), (x, y, yaw)
        hits += got
    assert 0 < hits < 3000                                # both answers occur
