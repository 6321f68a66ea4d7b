"""The three committed scenes: our downsampled, weighted Mean-Shift against plain scikit-learn Mean-Shift on all
frontier cells, and the safety of every explorer's goal."""
from __future__ import annotations

import numpy as np
import pytest
from sklearn.cluster import MeanShift

from conftest import FIXTURES
from test_explore_support import snapshot

from runtime.explore import make_explorer
from runtime.explore.config import FrontierConfig
from runtime.explore.rescue import rescue
from runtime.messages import Goal

SCENES = ["rooms_a", "rooms_b", "rooms_c"]


def load(name: str):
    data = np.load(FIXTURES / "explore" / f"{name}.npz")
    return snapshot(data["tri"], tuple(float(v) for v in data["robot_xy"]), float(data["resolution_m"]))


def cells_xy(result, res=0.05) -> np.ndarray:
    return np.stack([(result.cells[:, 1] + 0.5) * res, (result.cells[:, 0] + 0.5) * res], axis=1)


def nearest_of_ours(reference: np.ndarray, ours: np.ndarray) -> np.ndarray:
    d = np.hypot(reference[:, None, 0] - ours[None, :, 0], reference[:, None, 1] - ours[None, :, 1])
    return d.min(axis=1)


@pytest.mark.parametrize("name", SCENES)
def test_every_plain_meanshift_centre_has_one_of_ours_within_half_a_bandwidth(name):
    snap = load(name)
    cfg = FrontierConfig()
    result = rescue(snap, cfg)
    assert result.cells.shape[0] > 150 and result.n_groups >= 3          # a scene worth the name
    assert result.points_xy_m.shape[0] < result.cells.shape[0] / 2       # the downsampling did something
    plain = MeanShift(bandwidth=cfg.bandwidth_m, bin_seeding=True).fit(cells_xy(result)).cluster_centers_
    gap = nearest_of_ours(plain, result.centres_xy_m)
    assert gap.max() <= cfg.bandwidth_m / 2, gap


@pytest.mark.slow
@pytest.mark.parametrize("name", SCENES)
def test_also_against_meanshift_seeded_from_every_cell(name):
    snap = load(name)
    cfg = FrontierConfig()
    result = rescue(snap, cfg)
    plain = MeanShift(bandwidth=cfg.bandwidth_m).fit(cells_xy(result)).cluster_centers_
    assert nearest_of_ours(plain, result.centres_xy_m).max() <= cfg.bandwidth_m / 2


@pytest.mark.parametrize("name", SCENES)
def test_rescue_candidates_are_reachable_cells_outside_the_inflation_next_to_their_frontier(name):
    snap = load(name)
    result = rescue(snap)
    ok = result.reachable
    assert ok.sum() > 0 and result.goal_cells.shape[0] == result.centres_xy_m.shape[0]
    iy, ix = result.goal_cells[ok, 0], result.goal_cells[ok, 1]
    assert np.all(np.isfinite(snap.reach_m[iy, ix])) and not snap.lethal[iy, ix].any()
    assert np.all(snap.tri[iy, ix] == 254)
    gap = np.hypot(iy[:, None] - result.cells[None, :, 0], ix[:, None] - result.cells[None, :, 1]).min(axis=1)
    assert gap.max() * 0.05 <= FrontierConfig().view_radius_m            # looks at its frontier from nearby
    np.testing.assert_allclose(result.path_m[ok], snap.reach_m[iy, ix], rtol=1e-6)
    # greedy: the cost is the path minus the weighted frontier length, and order sorts it
    np.testing.assert_allclose(result.cost, result.path_m - FrontierConfig().gain_weight * result.size_m)
    assert np.all(np.diff(result.cost[result.order][ok[result.order]]) >= 0)
    assert ok[result.order][:ok.sum()].all()                             # reachable ones first
    np.testing.assert_allclose(result.size_m.sum(), result.cells.shape[0] * 0.05)


@pytest.mark.parametrize("name", SCENES)
@pytest.mark.parametrize("explorer", ["frontier", "explore-lite", "nearest", "rrt"])
def test_every_explorer_sends_only_reachable_safe_goals(name, explorer):
    snap = load(name)
    e = make_explorer(explorer, None, 1)
    goals = []
    for k in range(30):
        out = e.step(snap, 0.1 * k, 0.0)
        if isinstance(out, Goal):
            goals.append(out)
            e.report(out, "failed")                  # ask for the next one
    assert goals, explorer
    for g in goals:
        iy, ix = snap.geometry.cell_of(g.x_m, g.y_m)
        assert np.isfinite(snap.reach_m[iy, ix]) and not snap.lethal[iy, ix] and snap.tri[iy, ix] == 254
        assert g.source == explorer
