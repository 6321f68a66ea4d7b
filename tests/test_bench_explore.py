"""`hexplore bench explore`: the per-run files, the JSON of all rows and the curves picture, recomputable."""
from __future__ import annotations

import csv
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from runtime.bench.explore_sweep import code_sha256
from runtime.mapping.mapio import FREE, load_map
from tests.conftest import REPO, assert_clean_error

DEMO = REPO / "drivers" / "sim" / "maps" / "dm_train_img_1605_c10.yaml"


def test_bench_explore_writes_recomputable_files(cli, tmp_path):
    maps = tmp_path / "maps"
    maps.mkdir()
    for suffix in (".yaml", ".png"):
        shutil.copy(DEMO.with_suffix(suffix), maps / ("small" + suffix))
    (maps / "small.yaml").write_text((maps / "small.yaml").read_text().replace(DEMO.stem + ".png", "small.png"))
    out = tmp_path / "out"
    proc = cli("bench", "explore", "--maps", str(maps), "--explorer", "frontier", "--explorer", "nearest",
               "--out", str(out), "--json", str(out / "all.json"), "--sensor", "scan2d", "--max-sim-s", "15",
               "--seed", "7", timeout=600)
    assert proc.returncode == 0, proc.stderr[-800:]
    rows = json.loads((out / "all.json").read_text())
    assert [(r["map"], r["explorer"]) for r in rows["rows"]] == [("small", "frontier"), ("small", "nearest")]
    assert rows["args"]["seed"] == 7 and rows["args"]["sensor"] == "scan2d"
    truth = load_map(maps / "small.yaml")
    free = truth.tri == FREE
    for row in rows["rows"]:
        d = out / "small" / row["explorer"]
        s = json.loads((d / "summary.json").read_text())
        assert s == row
        png = cv2.imread(str(d / "map.png"), cv2.IMREAD_UNCHANGED)
        assert png.shape == truth.tri.shape
        assert s["coverage"] == pytest.approx(np.sum((png == FREE) & free) / free.sum(), abs=1e-5)
        xy = np.array([[float(r["x"]), float(r["y"])] for r in csv.DictReader(open(d / "trajectory.csv"))])
        assert s["path_length_m"] == pytest.approx(np.sum(np.hypot(*np.diff(xy, axis=0).T)), abs=0.01)
        assert {p.name for p in d.iterdir()} == {"map.png", "trajectory.csv", "summary.json", "map.yaml",
                                                 "map_runtime.png", "trajectory.png", "coverage_curve.json"}
        curve = json.loads((d / "coverage_curve.json").read_text())
        assert curve[-1][1] == pytest.approx(s["coverage"], abs=0.01)
        if s["distance_to_target_m"] is not None:
            assert s["distance_to_target_m"] <= s["path_length_m"] + 1e-6
        assert s["decisions"] >= 1 and s["decision_ms_p50"] is not None
    by = {r["explorer"]: r for r in rows["rows"]}
    assert 1 <= by["frontier"]["rescues"] <= by["frontier"]["decisions"]     # every frontier goal is a rescue's
    assert by["nearest"]["rescues"] == 0
    assert cv2.imread(str(out / "coverage_vs_distance.png")) is not None
    table = {line.split()[0]: line for line in proc.stdout.splitlines() if line.startswith(("frontier", "nearest"))}
    assert set(table) == {"frontier", "nearest"}                         # the per-explorer summary is printed
    assert "[1/2, ETA " in proc.stdout and "[2/2] small/" in proc.stdout     # progress, with an ETA until the last

    # an interrupted sweep: one run's summary (written last) is missing; --resume runs only that one again
    kept = (out / "small" / "frontier" / "summary.json").stat().st_mtime_ns
    (out / "small" / "nearest" / "summary.json").unlink()
    args = ["bench", "explore", "--maps", str(maps), "--explorer", "frontier", "--explorer", "nearest", "--out",
            str(out), "--json", str(out / "all.json"), "--sensor", "scan2d", "--max-sim-s", "15", "--resume"]
    again = cli(*args, "--seed", "7", timeout=600)
    assert again.returncode == 0, again.stderr[-800:]
    assert "resuming: 1 of 2 runs already in" in again.stdout
    assert "small/frontier:" not in again.stdout and "[2/2] small/nearest:" in again.stdout
    assert (out / "small" / "frontier" / "summary.json").stat().st_mtime_ns == kept
    resumed = json.loads((out / "all.json").read_text())["rows"]
    assert [(r["map"], r["explorer"]) for r in resumed] == [("small", "frontier"), ("small", "nearest")]
    assert resumed[0] == by["frontier"] and resumed[1]["coverage"] == pytest.approx(by["nearest"]["coverage"])
    # other options are refused, in one line, rather than mixed into the same folder
    other = cli(*args, "--seed", "8", timeout=600)
    assert "other options (seed 7 -> 8" in assert_clean_error(other)
    # and so is other code (a git pull between the two commands): sweep.json records the code's hash
    record = json.loads((out / "sweep.json").read_text())
    assert record["code_sha256"] == code_sha256()
    (out / "sweep.json").write_text(json.dumps({**record, "code_sha256": "0" * 64}))
    pulled = cli(*args, "--seed", "7", timeout=600)
    assert "other options (code_sha256 " in assert_clean_error(pulled)


def test_the_code_hash_follows_every_source_file_of_runtime_and_drivers(tmp_path):
    for package in ("runtime", "drivers"):
        (tmp_path / package / "sub").mkdir(parents=True)
        (tmp_path / package / "sub" / "a.py").write_text("x = 1\n")
    before = code_sha256(tmp_path)
    assert code_sha256(tmp_path) == before
    (tmp_path / "drivers" / "sub" / "a.py").write_text("x = 2\n")
    edited = code_sha256(tmp_path)
    (tmp_path / "runtime" / "sub" / "b.py").write_text("")
    added = code_sha256(tmp_path)
    assert len({before, edited, added}) == 3
    (tmp_path / "runtime" / "notes.txt").write_text("not code")
    assert code_sha256(tmp_path) == added


def test_aggregate_counts_only_maps_that_allow_the_target():
    from runtime.bench.explore_sweep import aggregate
    row = dict(explorer="x", coverage=0.96, distance_to_target_m=10.0, decision_ms_p50=1.0, decision_ms_p99=2.0,
               collisions=0, false_free_fraction=0.01, termination="no_frontier")
    rows = [dict(row, observable_fraction=1.0), dict(row, observable_fraction=0.9, coverage=0.89,
                                                     distance_to_target_m=None),
            dict(row, observable_fraction=0.99, coverage=0.5, distance_to_target_m=None, termination="stuck")]
    (a,) = aggregate(rows)
    assert (a["reached"], a["observable_ok"], a["runs"]) == (1, 2, 3)
    assert a["median_distance_to_target_m"] == 10.0 and a["terminations"] == {"no_frontier": 2, "stuck": 1}
    assert a["dqn_goal_share"] is None                                   # no DQN goals: not a learned explorer
    learned = [dict(rows[0], explorer="hybrid", dqn_goals=6, rescues=2), dict(rows[1], explorer="hybrid",
                                                                            dqn_goals=1, rescues=3)]
    (h,) = aggregate(learned)
    assert h["dqn_goal_share"] == 7 / 12                                 # goals from the DQN over all goals


def test_bench_explore_rejects_bad_requests(cli, tmp_path):
    assert_clean_error(cli("bench", "explore", "--maps", str(tmp_path), "--explorer", "frontier",
                           "--out", str(tmp_path / "o")))                      # a folder with no maps
    bad = tmp_path / "bad.toml"
    bad.write_text("[mapping]\nresolution_m = 'fine'\n")
    line = assert_clean_error(cli("bench", "explore", "--maps", str(DEMO), "--explorer", "frontier",
                                  "--out", str(tmp_path / "o"), "--config", str(bad)))
    assert "mapping.resolution_m" in line


def _children(pid: int) -> list[int]:
    """The live processes whose parent is ``pid`` (from /proc)."""
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid and fields[0] != "Z":
            out.append(int(stat.parent.name))
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def test_a_sweep_stopped_by_sigterm_takes_its_workers_with_it(tmp_path):
    """SIGTERM to ``bench explore --jobs 2`` (timeout, systemd, kill) used to end the parent alone: its two
    workers ran on for minutes, writing into the folder a --resume would read. Now they end with it."""
    env = dict(os.environ)
    env.pop("HEXPLORE_DEBUG", None)
    workers: list[int] = []
    proc = subprocess.Popen([sys.executable, "-m", "runtime.cli", "bench", "explore", "--maps", str(DEMO),
                             "--explorer", "frontier", "--explorer", "nearest", "--out", str(tmp_path / "out"),
                             "--sensor", "scan2d", "--max-sim-s", "600", "--jobs", "2"],
                            cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120.0
        while time.monotonic() < deadline and len(workers) < 3 and proc.poll() is None:   # 2 workers + the tracker
            time.sleep(0.2)
            workers = _children(proc.pid)
        assert len(workers) >= 3, workers
        time.sleep(3.0)                                       # the workers are in their runs
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline and any(_alive(p) for p in workers):
        time.sleep(0.1)
    left = [p for p in workers if _alive(p)]
    for p in left:                                            # this test's own strays, by pid
        os.kill(p, signal.SIGKILL)
    assert proc.returncode == 130, err[-500:]
    assert "stopped with 0 of 2 runs done; --resume continues" in err and "Traceback" not in err
    assert not left
