"""The compiled weighted Mean-Shift against scikit-learn's MeanShift (the reference it replaces)."""
from __future__ import annotations

import numpy as np
import pytest
from sklearn.cluster import MeanShift, get_bin_seeds

from runtime.explore.meanshift import bin_seeds, mean_shift


def blobs(seed: int, n_blobs: int = 5, per_blob: int = 120, spread: float = 0.4) -> np.ndarray:
    rng = np.random.default_rng(seed)
    centres = rng.uniform(0.0, 12.0, (n_blobs, 2))
    return np.concatenate([rng.normal(c, spread, (per_blob, 2)) for c in centres])


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("bin_seeding", [False, True])
def test_unit_weights_reproduce_sklearn_exactly(seed, bin_seeding):
    x = blobs(seed)
    ref = MeanShift(bandwidth=1.0, bin_seeding=bin_seeding).fit(x).cluster_centers_
    seeds = bin_seeds(x, 1.0) if bin_seeding else None
    ours, intensity = mean_shift(x, 1.0, seeds=seeds)
    assert ours.shape == ref.shape
    np.testing.assert_allclose(ours, ref, atol=1e-9)          # same centres in the same order
    assert np.all(np.diff(intensity) <= 0)                     # strongest first


@pytest.mark.parametrize("seed", [3, 4])
def test_bin_seeds_match_sklearn(seed):
    x = blobs(seed) * 3.0
    ref = get_bin_seeds(x, 1.0)
    ours = bin_seeds(x, 1.0)
    key = lambda a: a[np.lexsort((a[:, 1], a[:, 0]))]
    np.testing.assert_array_equal(key(ours), key(ref))


@pytest.mark.filterwarnings("ignore:Binning data failed")
def test_bin_seeds_fall_back_to_points_when_every_point_has_its_own_bin():
    x = np.array([[0.0, 0.0], [5.0, 5.0], [10.0, 0.0]])
    np.testing.assert_array_equal(bin_seeds(x, 1.0), x)
    np.testing.assert_array_equal(get_bin_seeds(x, 1.0), x)


def test_weights_act_like_repeated_points():
    rng = np.random.default_rng(7)
    base = np.round(blobs(7, per_blob=60), 1)               # many exact duplicates
    uniq, counts = np.unique(base, axis=0, return_counts=True)
    rep, _ = mean_shift(base, 1.0, seeds=bin_seeds(base, 1.0))
    wtd, _ = mean_shift(uniq, 1.0, weights=counts.astype(float), seeds=bin_seeds(base, 1.0))
    assert rep.shape == wtd.shape
    np.testing.assert_allclose(np.sort(wtd, axis=0), np.sort(rep, axis=0), atol=1e-9)
    assert rng is not None


def test_weighted_centre_moves_toward_heavy_points():
    pts = np.array([[0.0, 0.0], [0.6, 0.0]])
    light, _ = mean_shift(pts, 1.0, weights=np.array([1.0, 1.0]), seeds=np.array([[0.3, 0.0]]))
    heavy, _ = mean_shift(pts, 1.0, weights=np.array([1.0, 3.0]), seeds=np.array([[0.3, 0.0]]))
    assert light[0, 0] == pytest.approx(0.3)
    assert heavy[0, 0] == pytest.approx(0.45)


def test_empty_input_and_seeds_far_from_points():
    c, i = mean_shift(np.zeros((0, 2)), 1.0)
    assert c.shape == (0, 2) and i.shape == (0,)
    c, _ = mean_shift(np.array([[0.0, 0.0]]), 0.5, seeds=np.array([[5.0, 5.0]]))
    assert c.shape == (0, 2)                                   # a seed that sees nothing is dropped
