"""The bench helpers: timing returns one number per repetition; information gain of full vs semi mapping."""
from __future__ import annotations

import numpy as np
import pytest

from runtime.bench.mapping import MapBenchScene, bench_map_update, information_gain, warm_up
from runtime.mapping.mapio import OCCUPIED

from mapping_scenes import Truth, constant_velocity, odometry, revolution


def corridor_world() -> Truth:
    """A 10 x 7 m room with a pillar: some walls within 4 m of the path, some beyond."""
    occ = np.zeros((140, 200), dtype=bool)
    occ[0, :] = occ[-1, :] = occ[:, 0] = occ[:, -1] = True
    occ[60:80, 120:130] = True
    return Truth(occ, 0.05, (-5.0, -3.5))


def drive_scene(n_revs: int = 8):
    truth = corridor_world()
    pose_at = constant_velocity(-3.0, -0.5, 0.0, 1.0, 0.0)
    scans = [revolution(truth, pose_at, 0.1 * i, index=i) for i in range(n_revs)]
    return scans, odometry(pose_at, 0.0, 0.1 * n_revs + 0.05)


def test_full_mapping_gains_more_known_cells_per_metre_than_semi():
    scans, odo = drive_scene()
    gain = information_gain(scans, odo)
    assert gain["path_m"] == pytest.approx(0.8, abs=0.03)
    assert gain["full_skipped"] == gain["semi_skipped"] == 0
    assert gain["semi_known_cells"] > 500                   # the near walls and the free space before them
    assert gain["full_known_cells"] > 1.5 * gain["semi_known_cells"]
    assert gain["full_known_cells_per_m"] == pytest.approx(gain["full_known_cells"] / gain["path_m"])
    assert gain["full_over_semi"] > 1.5
    assert gain["full_entropy_drop_bits"] > gain["semi_entropy_drop_bits"] > 0


def test_bench_times_every_repetition_after_prefill():
    assert warm_up() >= 0.0
    scans, odo = drive_scene(6)
    times = bench_map_update(MapBenchScene(scans, odo, prefill=3), reps=7)
    assert len(times) == 7 and all(t > 0 for t in times)


def test_bench_refuses_a_scene_with_nothing_to_time():
    scans, odo = drive_scene(2)
    with pytest.raises(ValueError, match="prefill"):
        bench_map_update(MapBenchScene(scans, odo, prefill=2), reps=1)


def test_semi_maps_only_what_returned():
    scans, odo = drive_scene(3)
    from runtime.bench.mapping import full_pose_buffer
    from runtime.mapping.config import MappingConfig
    from runtime.mapping.stage import MapStage
    stage = MapStage(MappingConfig(mode="semi"))
    poses = full_pose_buffer(odo)
    for s in scans:
        stage.step(s, poses, s.stamp_s)
    occupied = stage.grid.tri == OCCUPIED
    assert occupied.sum() > 50
    # no no-return beam cleared anything: every known cell lies on a segment to a hit, so within 4 m of the path
    g = stage.grid.geometry
    iy, ix = np.nonzero(stage.grid.tri != 205)
    x = g.origin_x_m + (ix + 0.5) * g.resolution_m
    y = g.origin_y_m + (iy + 0.5) * g.resolution_m
    assert (np.hypot(x - (-3.0), y + 0.5) <= 4.0 + 0.4).all()
