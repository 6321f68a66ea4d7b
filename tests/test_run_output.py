"""The per-run bench files: placement of the odom grid into the truth frame and figures recomputable from files."""
from __future__ import annotations

import csv
import json
import math

import cv2
import numpy as np
import pytest

from drivers.sim.harness.outputs import coverage, false_free_fraction, place_in_map, write_run
from runtime.mapping.mapio import FREE, OCCUPIED, UNKNOWN, MapFile
from runtime.mapping.snapshot import GridGeometry


def truth_map() -> MapFile:
    tri = np.full((40, 60), OCCUPIED, np.uint8)
    tri[5:35, 5:55] = FREE
    tri[10:30, 30:32] = OCCUPIED
    return MapFile(tri=tri, resolution_m=0.05, origin=(0.0, 0.0, 0.0), start=(1.0, 1.0, 0.0))


def odom_grid_from_truth(truth: MapFile, start: tuple[float, float, float]) -> tuple[np.ndarray, GridGeometry]:
    """Build the grid a perfect runtime would have: sample the truth at odom cell centres."""
    geom = GridGeometry(0.05, -4.0, -4.0, 160, 160)
    iy, ix = np.mgrid[0:geom.height, 0:geom.width]
    xo = geom.origin_x_m + (ix + 0.5) * 0.05
    yo = geom.origin_y_m + (iy + 0.5) * 0.05
    c, s = math.cos(start[2]), math.sin(start[2])
    xm = start[0] + c * xo - s * yo
    ym = start[1] + s * xo + c * yo
    col = np.floor(xm / 0.05).astype(int)
    row = truth.height - 1 - np.floor(ym / 0.05).astype(int)
    ok = (col >= 0) & (col < truth.width) & (row >= 0) & (row < truth.height)
    tri = np.full(iy.shape, UNKNOWN, np.uint8)
    tri[ok] = truth.tri[row[ok], col[ok]]
    return tri, geom


@pytest.mark.parametrize("theta", [0.0, math.pi / 2, -2.0])
def test_placement_recovers_the_truth(theta):
    truth = truth_map()
    start = (1.0125, 1.0125, theta)       # off the cell grid and rotated
    tri, geom = odom_grid_from_truth(truth, start)
    placed = place_in_map(tri, geom, start, truth)
    assert placed.shape == truth.tri.shape
    agree = np.mean(placed == truth.tri)
    assert agree > 0.97                  # nearest-neighbour twice: only edge cells may differ
    assert set(np.unique(placed)) <= {OCCUPIED, UNKNOWN, FREE}


def test_write_run_figures_match_the_files(tmp_path):
    truth = truth_map()
    start = (1.0, 1.0, 0.3)
    tri, geom = odom_grid_from_truth(truth, start)
    tri[:, 80:] = UNKNOWN                  # the runtime saw only part of it
    traj = np.array([[0.0, 1.0, 1.0, 0.3], [0.1, 1.1, 1.0, 0.3], [0.2, 1.1, 1.2, 0.3]])
    summary = write_run(tmp_path, truth, tri, geom, start, traj, {"map": "t", "explorer": "frontier"})
    png = cv2.imread(str(tmp_path / "map.png"), cv2.IMREAD_UNCHANGED)
    assert png.dtype == np.uint8 and png.shape == truth.tri.shape
    free = truth.tri == FREE
    assert summary["coverage"] == pytest.approx(coverage(png, free), abs=1e-6)
    assert 0.1 < summary["coverage"] < 0.95
    assert summary["false_free_fraction"] == pytest.approx(false_free_fraction(png, free), abs=1e-6)
    assert summary["path_length_m"] == pytest.approx(0.3)
    rows = list(csv.DictReader(open(tmp_path / "trajectory.csv")))
    assert list(rows[0]) == ["t", "x", "y", "yaw"] and len(rows) == 3
    assert json.loads((tmp_path / "summary.json").read_text())["explorer"] == "frontier"
    assert (tmp_path / "map.yaml").exists() and (tmp_path / "map_runtime.png").exists()
    assert (tmp_path / "trajectory.png").exists()
