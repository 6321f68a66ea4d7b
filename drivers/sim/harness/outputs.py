"""The per-run files of ``hexplore sim --out`` and ``hexplore bench explore`` (one writer serves both).

Under the run directory:
- ``map.png``: the runtime's final grid placed in the ground-truth ``map`` frame through the start pose
  (nearest neighbour), the truth PNG's height x width, row 0 at the top, values 0 / 205 / 254 only;
- ``trajectory.csv``: ``t,x,y,yaw``, the true pose in ``map``, seconds since start;
- ``summary.json``: the figures, every one recomputable from the files;
- ``map.yaml`` + ``map_runtime.png``: the runtime's own grid in ``odom`` (map_server format);
- ``trajectory.png``: the truth map with the runtime map tinted over it and the path drawn;
- ``coverage_curve.json``: the run's (path length m, coverage) samples.
"""
from __future__ import annotations

import csv
from runtime.cli import json_dumps
from pathlib import Path

import cv2
import numpy as np

from runtime.frames import Transform2D
from runtime.mapping.grid_io import FramePlacement, save_grid
from runtime.mapping.mapio import FREE, OCCUPIED, MapFile
from runtime.mapping.snapshot import GridGeometry


# summary.json's fields in the order the issue lists them; anything else follows.
SUMMARY_KEYS = ("map", "explorer", "coverage", "observable_fraction", "path_length_m", "distance_to_target_m",
                "false_free_fraction", "decisions", "rescues", "dqn_goals", "collisions", "decision_ms_p50",
                "decision_ms_p99", "decision_ms_by_source", "termination", "sim_s", "wall_s", "mode", "sensor",
                "localization", "model_sha256")


def map_placement(start_pose: tuple[float, float, float], truth: MapFile) -> FramePlacement:
    """Places odom grids onto the truth image (row 0 at the top): odom's origin is the start pose in ``map``."""
    return FramePlacement(Transform2D(*start_pose), truth.height, truth.width, truth.resolution_m,
                          (truth.origin[0], truth.origin[1]))


def place_in_map(tri: np.ndarray, geometry: GridGeometry, start_pose: tuple[float, float, float],
                 truth: MapFile) -> np.ndarray:
    """The odom grid ``tri`` (array[iy, ix], iy up) resampled onto the truth image."""
    return map_placement(start_pose, truth).place(tri, geometry)


def coverage(map_png: np.ndarray, truth_free: np.ndarray) -> float:
    """Cells 254 that are free in the truth / free cells in the truth."""
    n_free = int(truth_free.sum())
    return float(np.sum((map_png == FREE) & truth_free)) / n_free if n_free else 0.0


def false_free_fraction(map_png: np.ndarray, truth_free: np.ndarray) -> float:
    """Cells 254 that are walls in the truth / cells 254."""
    n = int(np.sum(map_png == FREE))
    return float(np.sum((map_png == FREE) & ~truth_free)) / n if n else 0.0


def path_length(xy: np.ndarray) -> float:
    xy = np.asarray(xy, dtype=np.float64)
    return float(np.sum(np.hypot(*np.diff(xy, axis=0).T))) if len(xy) > 1 else 0.0


def write_trajectory_csv(path: Path, rows: np.ndarray) -> None:
    """rows: (N, 4) t, x, y, yaw."""
    with path.open("w", newline="") as fh:
        wr = csv.writer(fh)
        wr.writerow(["t", "x", "y", "yaw"])
        for t, x, y, yaw in np.asarray(rows, dtype=np.float64):
            wr.writerow([f"{t:.3f}", f"{x:.4f}", f"{y:.4f}", f"{yaw:.5f}"])


def draw_trajectory(truth: MapFile, map_png: np.ndarray, xy_map: np.ndarray) -> np.ndarray:
    """Truth walls in black, what the runtime knows tinted (free green-ish, walls red), the path in blue."""
    img = np.full((truth.height, truth.width, 3), 255, np.uint8)
    img[truth.tri == OCCUPIED] = (40, 40, 40)
    img[(map_png == FREE)] = (200, 235, 200)
    img[(map_png == OCCUPIED)] = (60, 60, 220)
    img[(map_png == FREE) & (truth.tri == OCCUPIED)] = (0, 160, 255)   # false free: orange
    if len(xy_map) > 1:
        res = truth.resolution_m
        cols = (xy_map[:, 0] - truth.origin[0]) / res
        rows = truth.height - (xy_map[:, 1] - truth.origin[1]) / res
        pts = np.stack([cols, rows], axis=1).round().astype(np.int32).reshape(-1, 1, 2)
        cv2.polylines(img, [pts], False, (200, 60, 0), 1, cv2.LINE_AA)
        cv2.circle(img, tuple(int(v) for v in pts[0, 0]), 3, (0, 160, 0), -1)
        cv2.circle(img, tuple(int(v) for v in pts[-1, 0]), 3, (0, 0, 200), -1)
    scale = max(1, int(round(600 / max(truth.height, truth.width))))
    if scale > 1:
        img = cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
    return img


def write_run(out_dir: Path, truth: MapFile, tri: np.ndarray, geometry: GridGeometry,
              start_pose: tuple[float, float, float], trajectory: np.ndarray, summary: dict,
              curve: list[tuple[float, float]] | None = None) -> dict:
    """Write every per-run file. ``summary`` holds the run's own figures; the map-derived ones (coverage,
    false_free_fraction, path_length_m) are computed here from what is written, so they always agree."""
    out_dir.mkdir(parents=True, exist_ok=True)
    map_png = place_in_map(tri, geometry, start_pose, truth)
    if not cv2.imwrite(str(out_dir / "map.png"), map_png):
        raise OSError(f"{out_dir / 'map.png'}: could not write")
    write_trajectory_csv(out_dir / "trajectory.csv", trajectory)
    truth_free = truth.tri == FREE
    summary = dict(summary)
    summary["coverage"] = round(coverage(map_png, truth_free), 6)
    summary["false_free_fraction"] = round(false_free_fraction(map_png, truth_free), 6)
    summary["path_length_m"] = round(path_length(np.asarray(trajectory)[:, 1:3]), 3)
    save_grid(out_dir / "map.yaml", tri, geometry, image_name="map_runtime.png", extra={"frame": "odom"})
    cv2.imwrite(str(out_dir / "trajectory.png"), draw_trajectory(truth, map_png, np.asarray(trajectory)[:, 1:3]))
    summary = {**{k: summary[k] for k in SUMMARY_KEYS if k in summary},
               **{k: v for k, v in summary.items() if k not in SUMMARY_KEYS}}
    if curve is not None:       # (path length m, coverage) samples: the run's coverage-vs-distance curve
        rounded = [(round(d, 3), round(c, 5)) for d, c in curve]
        (out_dir / "coverage_curve.json").write_text(json_dumps(rounded) + "\n")
    # summary.json last, whole (written aside, then renamed): its presence says the run's files are complete
    # (`bench explore --resume` reuses such a run)
    partial = out_dir / "summary.json.partial"
    partial.write_text(json_dumps(summary, indent=1, sort_keys=False) + "\n")
    partial.replace(out_dir / "summary.json")
    return summary


def draw_coverage_curves(curves: dict[str, list[tuple[float, float]]], path: Path,
                         target: float | None = 0.95, title: str = "coverage vs distance") -> None:
    """One polyline per label: points (distance_m, coverage). Plain OpenCV so the bench needs no plotting lib."""
    w, h, margin = 900, 560, 60
    img = np.full((h, w, 3), 255, np.uint8)
    max_d = max([d for pts in curves.values() for d, _ in pts] + [1.0])
    def to_px(d: float, c: float) -> tuple[int, int]:
        return (int(margin + d / max_d * (w - 2 * margin)), int(h - margin - c * (h - 2 * margin)))
    cv2.rectangle(img, to_px(0, 0), to_px(max_d, 1.0), (0, 0, 0), 1)
    for k in range(0, 11, 2):
        c = k / 10
        cv2.putText(img, f"{c:.1f}", (10, to_px(0, c)[1] + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1)
    for k in range(6):
        d = max_d * k / 5
        cv2.putText(img, f"{d:.0f} m", (to_px(d, 0)[0] - 15, h - margin + 18), cv2.FONT_HERSHEY_SIMPLEX, 0.4,
                    (0, 0, 0), 1)
    if target is not None:
        cv2.line(img, to_px(0, target), to_px(max_d, target), (180, 180, 180), 1)
    cv2.putText(img, title, (margin, 30), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 0, 0), 1)
    palette = [(200, 60, 0), (0, 140, 0), (0, 0, 200), (160, 0, 160), (0, 150, 200), (100, 100, 0),
               (40, 40, 40), (200, 0, 100)]
    for k, (label, pts) in enumerate(sorted(curves.items())):
        colour = palette[k % len(palette)]
        if len(pts) > 1:
            arr = np.array([to_px(d, c) for d, c in pts], np.int32).reshape(-1, 1, 2)
            cv2.polylines(img, [arr], False, colour, 1, cv2.LINE_AA)
        if len(curves) <= 16:          # bottom right: coverage curves rise to the top there, never stay low
            y = h - margin - 16 * (len(curves) - k) + 4
            cv2.putText(img, label, (w - margin - 260, y), cv2.FONT_HERSHEY_SIMPLEX, 0.4, colour, 1)
    cv2.imwrite(str(path), img)
