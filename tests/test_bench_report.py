"""`hexplore bench report`: paired ratios, reach counts, decision times and pictures from bench explore folders.

The folders are written here in bench explore's own file layout (sweep.json, per-run summary.json,
coverage_curve.json, map_runtime.png + map.yaml), with values chosen so every figure can be checked by hand."""
from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from runtime.bench.explore_report import load_runs, median_curve, report
from tests.conftest import assert_clean_error

# (seed, map) -> explorer -> (distance to 95 % or None, observable fraction, decision p99 ms, dqn goals, rescues)
RUNS = {
    (7, "a"): {"hybrid": (50.0, 1.0, 0.5, 9, 1), "frontier": (60.0, 1.0, 1.0, 0, 10)},
    (7, "b"): {"hybrid": (90.0, 1.0, 0.6, 8, 2), "frontier": (80.0, 1.0, 2.0, 0, 10)},
    (7, "c"): {"hybrid": (None, 0.90, 0.7, 5, 5), "frontier": (70.0, 0.90, 3.0, 0, 10)},   # cannot reach: left out
    (8, "a"): {"hybrid": (40.0, 1.0, 0.5, 10, 0), "frontier": (50.0, 1.0, 1.5, 0, 10)},
    (8, "b"): {"hybrid": (None, 1.0, 0.8, 7, 3), "frontier": (75.0, 1.0, 2.5, 0, 10)},     # a miss
    (8, "c"): {"hybrid": (30.0, 0.90, 0.9, 6, 4), "frontier": (None, 0.90, 4.0, 0, 10)},
}
AREA_PX = {"a": 100, "b": 900, "c": 400}           # free pixels of map_runtime.png: a small, c middle, b large


def _write(root: Path) -> list[Path]:
    folders = []
    for seed in (7, 8):
        folder = root / f"s{seed}"
        folder.mkdir(parents=True)
        (folder / "sweep.json").write_text(json.dumps({"seed": seed, "target": 0.95, "sensor": "scan2d"}))
        folders.append(folder)
    for (seed, name), runs in RUNS.items():
        for explorer, (d95, obs, p99, dqn, rescues) in runs.items():
            run = root / f"s{seed}" / name / explorer
            run.mkdir(parents=True)
            summary = {"map": name, "explorer": explorer, "coverage": 0.99 if d95 else 0.6,
                       "observable_fraction": obs, "distance_to_target_m": d95, "decision_ms_p50": p99 / 2,
                       "decision_ms_p99": p99, "collisions": 1 if (seed, name, explorer) == (8, "b", "frontier")
                       else 0, "dqn_goals": dqn if explorer == "hybrid" else 0, "rescues": rescues,
                       "termination": "no_frontier", "false_free_fraction": 0.0}
            (run / "summary.json").write_text(json.dumps(summary))
            (run / "coverage_curve.json").write_text(json.dumps([[0.0, 0.1], [d95 or 100.0, summary["coverage"]]]))
            img = np.zeros((30, 30), np.uint8)
            img.ravel()[: AREA_PX[name]] = 255
            cv2.imwrite(str(run / "map_runtime.png"), img)
            (run / "map.yaml").write_text("image: map_runtime.png\nresolution: 0.1\norigin: [0, 0, 0]\n")
    return folders


def test_ratios_are_paired_on_maps_and_seeds_both_reached(tmp_path):
    rows, target = load_runs(_write(tmp_path))
    assert target == 0.95 and len(rows) == 12
    rep = report(rows, target, "hybrid")
    by = {e["explorer"]: e for e in rep["explorers"]}
    fr, hy = by["frontier"], by["hybrid"]
    # observable >= 0.97: maps a and b of both seeds; hybrid missed (8, b)
    assert (hy["reached"], hy["observable_ok"], fr["reached"], fr["observable_ok"]) == (3, 4, 4, 4)
    assert hy["missed"] == ["b@8"]
    assert fr["pairs"] == 3                                     # (7,a) (7,b) (8,a)
    assert fr["paired_ratio_main_over_it"] == pytest.approx(float(np.median([50 / 60, 90 / 80, 40 / 50])))
    assert fr["main_shorter_share"] == pytest.approx(2 / 3)
    assert fr["median_distance_to_target_m"] == pytest.approx(float(np.median([60, 80, 50, 75])))
    assert hy["dqn_goal_share"] == pytest.approx(45 / 60) and fr["dqn_goal_share"] is None
    assert fr["collisions"] == 1 and hy["collisions"] == 0
    # thirds by the main explorer's explored area: map a (1 m^2) is the small third, b (9 m^2) the large one
    assert fr["decision_ms_p99_small_maps"] == pytest.approx(np.median([1.0, 1.5]))
    assert fr["decision_ms_p99_large_maps"] == pytest.approx(np.median([2.0, 2.5]))
    assert hy["decision_ms_p99"] == pytest.approx(np.median([0.5, 0.6, 0.7, 0.5, 0.8, 0.9]))


def test_median_curve_holds_each_runs_last_coverage():
    curves = [[(0.0, 0.0), (10.0, 1.0)], [(0.0, 0.0), (5.0, 0.5)], [(0.0, 0.2), (2.0, 0.1), (20.0, 0.9)]]
    med = dict(median_curve(curves, step_m=5.0))
    assert med[0.0] == pytest.approx(0.0)
    assert med[5.0] == pytest.approx(0.2)       # 0.0 (the first run is still at its 0 m point), 0.5, 0.2 (not 0.1)
    assert med[10.0] == pytest.approx(0.5)      # 1.0, 0.5 (ended: kept), 0.2
    assert med[20.0] == pytest.approx(0.9)


def test_cli_prints_the_table_and_writes_the_pictures(cli, tmp_path):
    folders = _write(tmp_path / "runs")
    out = tmp_path / "report"
    proc = cli("bench", "report", *map(str, folders), "--main", "hybrid", "--out", str(out))
    assert proc.returncode == 0, proc.stderr[-500:]
    line = next(ln for ln in proc.stdout.splitlines() if ln.startswith("frontier"))
    assert " 4/4 " in line and " 0.833 " in line               # the paired median of 0.833, 1.125 and 0.8
    rep = json.loads((out / "report.json").read_text())
    assert rep["seeds"] == [7, 8]
    for name in ("coverage_hybrid.png", "coverage_frontier.png", "coverage_median.png"):
        assert cv2.imread(str(out / name)) is not None


def test_bad_folders_and_names_are_one_line_errors(cli, tmp_path):
    folders = _write(tmp_path / "runs")
    assert "not a bench explore folder" in assert_clean_error(cli("bench", "report", str(tmp_path)))
    assert "appears twice" in assert_clean_error(cli("bench", "report", str(folders[0]), str(folders[0])))
    assert "not among the explorers" in assert_clean_error(cli("bench", "report", str(folders[0]), "--main", "rrt"))
    (folders[1] / "a" / "hybrid" / "summary.json").write_text("{not json")
    assert "unreadable summary" in assert_clean_error(cli("bench", "report", str(folders[1])))


def test_a_reader_that_goes_away_is_not_an_error(tmp_path):
    import subprocess
    import sys
    folders = _write(tmp_path / "runs")
    cmd = f"{sys.executable} -m runtime.cli bench report {folders[0]} {folders[1]} | true"
    proc = subprocess.run(["bash", "-c", cmd], capture_output=True, text=True, timeout=120,
                          cwd=Path(__file__).resolve().parents[1])
    assert "error" not in proc.stderr and "Traceback" not in proc.stderr, proc.stderr


def test_two_models_of_one_explorer_are_two_explorers(tmp_path):
    folders = _write(tmp_path / "runs")
    other = tmp_path / "runs" / "s7_other_model"
    (other / "a" / "hybrid").mkdir(parents=True)
    (other / "sweep.json").write_text(json.dumps({"seed": 7, "target": 0.95}))
    summary = json.loads((folders[0] / "a" / "hybrid" / "summary.json").read_text())
    (folders[0] / "a" / "hybrid" / "summary.json").write_text(json.dumps({**summary, "model_sha256": "ab" * 32}))
    (other / "a" / "hybrid" / "summary.json").write_text(
        json.dumps({**summary, "distance_to_target_m": 45.0, "model_sha256": "cd" * 32}))
    rows, target = load_runs([folders[0], other])
    by = {(r["map"], r["explorer"]): r for r in rows}
    assert by[("a", "hybrid@abababab")]["distance_to_target_m"] == 50.0
    assert by[("a", "hybrid@cdcdcdcd")]["distance_to_target_m"] == 45.0
    rep = report(rows, target, "hybrid@cdcdcdcd")
    old = next(e for e in rep["explorers"] if e["explorer"] == "hybrid@abababab")
    assert old["pairs"] == 1 and old["paired_ratio_main_over_it"] == pytest.approx(45.0 / 50.0)
