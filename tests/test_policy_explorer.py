"""The dqn / hybrid explorers on real onnxruntime sessions of small test models whose Q-values the test sets:
the DQN's goal when one is valid, the rescue when none is, after a failure and on a repeat, frontier-only with an
event on a refused model, keeping a goal between decisions, the GRU state, and termination."""
from __future__ import annotations

import math

import numpy as np
import pytest

from runtime.explore.base import explorer_names, make_explorer
from runtime.explore.config import ExploreConfig
from runtime.mapping.layers import snapshot_from_tri
from runtime.mapping.snapshot import FREE, OCCUPIED, UNKNOWN, GridGeometry
from runtime.messages import Done, Goal, Severity
from runtime.policy.actions import action_table
from runtime.policy.config import PolicyConfig
from runtime.policy.explorer import PolicyExplorer
from runtime.policy.model_meta import ModelRefused
from tests.policy_models import linear_model

RES = 0.05
FAVOURITE = 27 + 5            # ring 2 (2 m), bearing 2 pi (5 + 1/3) / 27 ~ 71 deg: the test model's best action
SECOND = 27 + 20              # ring 2, ~ 271 deg: its second best


def _open_scene(robot=(0.0, 0.0)):
    """Known free within 2.5 m of the origin, unknown beyond: the ring-2 goals are valid, frontiers all round."""
    tri = np.full((160, 160), UNKNOWN, np.uint8)
    iy, ix = np.mgrid[0:160, 0:160]
    tri[np.hypot(-4.0 + (ix + 0.5) * RES, -4.0 + (iy + 0.5) * RES) < 2.5] = FREE
    return snapshot_from_tri(tri, GridGeometry(RES, -4.0, -4.0, 160, 160), robot, 0.0)


def _closed_room():
    """A fully known walled room: no frontier, no informative goal."""
    tri = np.full((120, 120), UNKNOWN, np.uint8)
    tri[5:115, 5:115] = OCCUPIED
    tri[9:111, 9:111] = FREE
    return snapshot_from_tri(tri, GridGeometry(RES, -3.0, -3.0, 120, 120), (0.0, 0.0), 0.0)


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    bias = np.zeros(81)
    bias[FAVOURITE], bias[SECOND] = 10.0, 5.0
    return linear_model(tmp_path_factory.mktemp("m") / "pref.onnx", bias=bias, scale=0.0)


def _config(model_path, **policy):
    return ExploreConfig(policy=PolicyConfig(model_path=str(model_path), **policy))


def _goal_of(action: int, robot=(0.0, 0.0)) -> np.ndarray:
    return action_table("rings").goals_xy(robot[0], robot[1], 0.0)[action]


def test_registered_by_name(model):
    assert {"dqn", "hybrid", "hybrid-untrained"} <= set(explorer_names())
    explorer = make_explorer("hybrid", _config(model), 0)
    assert isinstance(explorer, PolicyExplorer) and explorer.name == "hybrid" and explorer.model_path == str(model)


def test_the_dqn_goal_is_its_best_valid_action(model):
    explorer = make_explorer("hybrid", _config(model), 0)
    goal = explorer.step(_open_scene(), 0.0, 0.0)
    assert isinstance(goal, Goal) and goal.source == "dqn"
    assert math.dist((goal.x_m, goal.y_m), _goal_of(FAVOURITE)) <= 0.1          # through the adapter: one cell
    last = explorer.last
    assert last.status == "goal" and last.chosen == FAVOURITE
    np.testing.assert_allclose(last.costs[[FAVOURITE, SECOND, 0]], [-10.0, -5.0, 0.0], atol=1e-5)
    assert len(last.skipped) == 81 and last.skipped[FAVOURITE] == "" and last.skipped[54] == "not_free"
    assert explorer.dqn_goals == 1 and explorer.rescues == 0 and goal.info_gain >= 1.0


def test_dqn_skips_invalid_actions_in_q_order(tmp_path):
    """The best-Q action lies in unknown space (ring 3): the best *valid* one is taken."""
    bias = np.zeros(81)
    bias[54 + 5], bias[SECOND] = 20.0, 5.0
    explorer = make_explorer("dqn", _config(linear_model(tmp_path / "m.onnx", bias=bias, scale=0.0)), 0)
    goal = explorer.step(_open_scene(), 0.0, 0.0)
    assert goal.source == "dqn" and math.dist((goal.x_m, goal.y_m), _goal_of(SECOND)) <= 0.1
    assert explorer.last.skipped[54 + 5] == "not_free"


@pytest.mark.parametrize("policy, why", [({"min_info_gain_m2": 1e6}, "low_gain"),
                                         ({"min_goal_distance_m": 5.0}, "no_valid_action")])
@pytest.mark.parametrize("name", ["hybrid", "dqn"])
def test_rescue_when_no_action_is_valid(model, policy, why, name):
    explorer = make_explorer(name, _config(model, **policy), 0)
    h0 = explorer.session.h.copy()
    goal = explorer.step(_open_scene(), 0.0, 0.0)
    assert isinstance(goal, Goal) and goal.source == "rescue"
    assert explorer.rescues == 1 and explorer.dqn_goals == 0 and explorer.rescue_reasons == {why: 1}
    assert explorer.last.extra["rescue_why"] == why
    assert not np.allclose(explorer.session.h, h0)               # the GRU advanced on the rescue's decision too
    assert np.hypot(goal.x_m, goal.y_m) > 1.0                    # a frontier viewpoint, not the robot's cell


def test_hybrid_rescues_after_a_failure_and_on_a_repeat(model):
    explorer = make_explorer("hybrid", _config(model), 0)
    snap = _open_scene()
    first = explorer.step(snap, 0.0, 0.0)
    assert first.source == "dqn"
    explorer.report(first, "failed")
    second = explorer.step(snap, 0.5, 0.0)
    assert second.source == "rescue" and explorer.rescue_reasons == {"failed": 1}
    explorer.report(second, "reached")
    third = explorer.step(snap, 1.0, 0.0)                        # the DQN's best is still the failed goal
    assert third.source == "rescue" and explorer.rescue_reasons == {"failed": 1, "repeat": 1}
    assert explorer.last.skipped[FAVOURITE] == "repeat"
    assert math.dist((third.x_m, third.y_m), (first.x_m, first.y_m)) > 0.5
    assert explorer.rescue.blacklist.contains(first.x_m, first.y_m)   # the rescue will not go there either


def test_dqn_alone_takes_its_next_best_instead_of_repeating(model):
    explorer = make_explorer("dqn", _config(model), 0)
    snap = _open_scene()
    first = explorer.step(snap, 0.0, 0.0)
    explorer.report(first, "failed")
    second = explorer.step(snap, 0.5, 0.0)
    assert second.source == "dqn" and math.dist((second.x_m, second.y_m), _goal_of(SECOND)) <= 0.1
    assert explorer.last.skipped[FAVOURITE] == "repeat" and explorer.rescues == 0


def test_goal_is_kept_between_decisions_without_running_the_network(model):
    explorer = make_explorer("hybrid", _config(model), 0)
    snap = _open_scene()
    goal = explorer.step(snap, 0.0, 0.0)
    h = explorer.session.h.copy()
    for t in (0.5, 1.0, 2.0, 5.0):
        assert explorer.step(snap, t, 0.0) is None               # still safe and informative
    assert explorer.last.status == "keep"
    np.testing.assert_array_equal(explorer.session.h, h)         # no decision, no GRU step
    explorer.report(goal, "reached")
    assert isinstance(explorer.step(snap, 5.1, 0.0), Goal)       # a report decides at once
    assert not np.allclose(explorer.session.h, h)


def test_a_report_on_the_autonomys_copy_of_a_reissued_goal_still_counts(model):
    """A decision that re-issues the current goal's point is no new goal to the autonomy (it keeps its own
    object, stamped earlier); the report on that object must still free the explorer to decide again."""
    explorer = make_explorer("hybrid", _config(model), 0)
    snap = _open_scene()
    held = explorer.step(snap, 0.0, 0.0)
    again = explorer.decide(snap, 0.5)
    assert again != held and math.dist((again.x_m, again.y_m), (held.x_m, held.y_m)) < 0.01
    explorer.report(held, "reached")
    assert isinstance(explorer.step(snap, 0.6, 0.0), Goal)       # decided at once, not "kept"


def test_an_explored_goal_is_dropped(model):
    """Once the unknown around the goal is mapped, the next re-check decides again."""
    explorer = make_explorer("hybrid", _config(model), 0)
    goal = explorer.step(_open_scene(), 0.0, 0.0)
    tri = np.full((160, 160), UNKNOWN, np.uint8)
    tri[4:156, 4:156] = OCCUPIED
    tri[8:152, 8:152] = FREE                                     # all mapped now, walled in
    snap = snapshot_from_tri(tri, GridGeometry(RES, -4.0, -4.0, 160, 160), (0.0, 0.0), 0.0)
    result = explorer.step(snap, 1.0, 0.0)
    assert result is not None and result != goal                 # not kept: a new decision (here: Done)
    assert explorer.last.extra["dropped"] == "explored"


def test_done_when_the_rescue_is_done_and_nothing_is_valid(model):
    explorer = make_explorer("hybrid", _config(model), 0)
    done = explorer.step(_closed_room(), 0.0, 0.0)
    assert isinstance(done, Done) and done.reason == "no_frontier"
    assert explorer.step(_open_scene(), 1.0, 0.0) is done        # sticky
    assert explorer.last.status == "done:no_frontier"


def test_dqn_refuses_a_model_it_cannot_use(tmp_path):
    with pytest.raises(ModelRefused, match="no such model file"):
        make_explorer("dqn", _config(tmp_path / "missing.onnx"), 0)
    junk = tmp_path / "junk.onnx"
    junk.write_bytes(b"\x08\x01garbage" * 100)
    with pytest.raises(ModelRefused, match="junk.onnx"):
        make_explorer("dqn", _config(junk), 0)


def test_hybrid_runs_frontier_only_on_a_refused_model_and_says_so(tmp_path):
    bad = linear_model(tmp_path / "other_window.onnx", window_m=9.0)
    explorer = make_explorer("hybrid", _config(bad), 0)
    assert explorer.session is None and explorer.model_path is None and "window_m" in explorer.refused
    goal = explorer.step(_open_scene(), 2.0, 0.0)
    assert isinstance(goal, Goal) and goal.source == "rescue" and explorer.rescue_reasons == {"no_model": 1}
    events = explorer.take_events()
    assert len(events) == 1
    e = events[0]
    assert (e.kind, e.source, e.severity, e.stamp_s) == ("model_refused", "hybrid", Severity.WARNING, 2.0)
    assert "frontier-only" in e.detail and "window_m" in e.detail and "\n" not in e.detail
    explorer.report(goal, "reached")
    explorer.step(_open_scene(), 3.0, 0.0)
    assert explorer.take_events() == []                          # said once


def test_hybrid_untrained_uses_the_untrained_file_whatever_the_config_says(model):
    explorer = make_explorer("hybrid-untrained", _config(model), 0)
    assert explorer.name == "hybrid-untrained"
    assert explorer.model_path is None or explorer.model_path.endswith("hexplore_untrained.onnx")
    if explorer.session is None:                                 # until the exporter ships it
        assert "hexplore_untrained.onnx" in explorer.refused


def test_autonomy_passes_the_explorers_events_on(tmp_path):
    from runtime.app import Runtime  # noqa: F401  (the composition root imports cleanly with the new explorers)
    from runtime.autonomy import Autonomy
    from runtime.control.controller import DwaController
    from runtime.mapping.stage import MapStage
    from runtime.planning.astar import AStarPlanner
    from runtime.robot import RobotGeometry
    explorer = make_explorer("hybrid", _config(tmp_path / "missing.onnx"), 0)
    explorer.step(_open_scene(), 0.0, 0.0)
    autonomy = Autonomy(MapStage(), explorer, AStarPlanner(), DwaController(RobotGeometry()))
    kinds = [e.kind for e in autonomy.take_events()]
    assert kinds == ["model_refused"]
