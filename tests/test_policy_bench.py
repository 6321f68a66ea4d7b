"""``hexplore bench latency``'s policy figures (decision_ms, policy_onnx_ms, validity_ms, observation_ms) on a
real session of a test model, and what the bench says without a usable model. No timing value is asserted."""
from __future__ import annotations

import numpy as np

from runtime.bench import latency as bl
from runtime.explore.config import ExploreConfig
from runtime.mapping.layers import snapshot_from_tri
from runtime.mapping.snapshot import FREE, UNKNOWN, GridGeometry
from tests.policy_models import linear_model


def _snapshot():
    tri = np.full((200, 200), UNKNOWN, np.uint8)
    tri[40:160, 40:120] = FREE
    return snapshot_from_tri(tri, GridGeometry(0.05, -5.0, -5.0, 200, 200), (-1.0, 0.0), 0.3)


def test_policy_figures_with_a_model(tmp_path):
    model = linear_model(tmp_path / "m.onnx")
    fig = bl.policy_figures(_snapshot(), 9, ExploreConfig(), str(model))
    for name in bl.POLICY_STAGES:
        assert fig[f"{name}_n"] == 9
        assert 0.0 < fig[f"{name}_p50"] <= fig[f"{name}_p99"]
    assert "policy_model" not in fig
    table = bl.format_table({**_base(), **fig})
    assert "decision_ms" in table and "p99 <= 1 (rescue excluded)" in table


def test_without_a_usable_model_the_model_figures_are_left_out(tmp_path):
    fig = bl.policy_figures(_snapshot(), 3, ExploreConfig(), str(tmp_path / "absent.onnx"))
    assert "decision_ms_p50" not in fig and "policy_onnx_ms_p50" not in fig
    assert fig["validity_ms_n"] == 3 and fig["observation_ms_n"] == 3        # these need no model
    assert "absent.onnx: no such model file" in fig["policy_model"]
    assert "not timed" in bl.format_table({**_base(), **fig})


def _base() -> dict:
    fig = {"machine": "test", "threads": 1, "reps": 1, "scene_cells": 1, "scene_frontier_cells": 1,
           "scene_explored_fraction": 0.5, "scene_revolutions": 1, "scene_timed_revolutions": 1, "path_m": 1.0,
           "full_known_cells_per_m": 2.0, "semi_known_cells_per_m": 1.0, "full_over_semi": 2.0}
    for name in bl.STAGES:
        fig |= {f"{name}_p50": 1.0, f"{name}_p99": 1.0, f"{name}_n": 1}
    return fig
