"""The training env: Gymnasium's checker, determinism, the reward's parts, invalid actions, rescue charging."""
from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium", reason="the [train] extra is not installed")
from gymnasium.utils.env_checker import check_env  # noqa: E402

from export.env import EnvConfig, ExploreEnv, RewardConfig  # noqa: E402
from export.env_maps import map_splits, split_names  # noqa: E402
from tests.conftest import assert_clean_error  # noqa: E402
from tests.policy_models import conv_gru_model  # noqa: E402

MAP = Path(__file__).resolve().parents[1] / "drivers" / "sim" / "maps" / "dm_train_img_1605_c10.yaml"


@pytest.fixture(scope="module")
def env():
    return ExploreEnv([MAP], seed=3)


def _valid(obs, rng):
    valid = np.nonzero(obs["mask"])[0]
    return int(rng.choice(valid)) if valid.size else 0


def test_gymnasium_env_checker_passes():
    check_env(ExploreEnv([MAP], seed=0), skip_render_check=True)


def test_seeded_episode_is_deterministic():
    runs = []
    for _ in range(2):
        e = ExploreEnv([MAP], seed=11)
        obs, _ = e.reset(seed=5)
        rng = np.random.default_rng(1)
        trace = [obs["frame"].tobytes()]
        for _ in range(6):
            obs, r, term, trunc, info = e.step(_valid(obs, rng))
            trace += [obs["frame"].tobytes(), round(r, 12), info["total_path_m"]]
            if term or trunc:
                break
        runs.append(trace)
    assert runs[0] == runs[1]
    other = ExploreEnv([MAP], seed=11)
    obs, _ = other.reset(seed=6)
    assert obs["frame"].tobytes() != runs[0][0]      # another seed, another start


def test_observation_and_mask_follow_the_runtime(env):
    from runtime.policy.observation import ObservationBuilder
    from runtime.policy.validity import action_validity
    obs, _ = env.reset(seed=2)
    assert obs["frame"].shape == (1, 84, 84) and obs["frame"].dtype == np.uint8
    expected = ObservationBuilder(env.builder.spec).from_snapshot(env.snapshot)
    assert np.array_equal(obs["frame"][0], expected)
    mask = action_validity(env.snapshot, env.table, env.policy).mask
    assert np.array_equal(obs["mask"].astype(bool), mask) and mask.any()


def test_valid_step_moves_scans_and_pays_for_its_path(env):
    obs, info0 = env.reset(seed=4)
    w = env.config.reward
    action = int(np.nonzero(obs["mask"])[0][0])
    known_before = env._ep.stage.grid.known_cells
    obs, r, term, trunc, info = env.step(action)
    assert info["path_m"] > 0.3 and not info["invalid"]
    assert env._ep.stage.grid.known_cells >= known_before
    assert info["coverage"] >= info0["coverage"]
    # reward = entropy gain - path - turn: with the entropy weight zeroed it is exactly the motion's cost
    cheap = ExploreEnv([MAP], EnvConfig(reward=RewardConfig(entropy_per_bit=0.0)), seed=3)
    obs, _ = cheap.reset(seed=4)
    _, r0, _, _, info = cheap.step(action)
    assert r0 == pytest.approx(-w.path_per_m * info["path_m"] - w.turn_per_rad * info["turn_rad"])
    assert r > r0                                    # what it saw was worth something


def test_invalid_action_costs_and_does_not_move(env):
    obs, _ = env.reset(seed=7)
    invalid = np.nonzero(obs["mask"] == 0)[0]
    assert invalid.size
    pose = env._ep.pose_map
    obs2, r, term, trunc, info = env.step(int(invalid[0]))
    assert info["invalid"] and r == -env.config.reward.invalid_penalty
    assert env._ep.pose_map == pose and info["path_m"] == 0.0
    assert np.array_equal(obs2["frame"], obs["frame"])


def test_no_valid_action_runs_rescue_and_charges_its_path():
    policy = dataclasses.replace(EnvConfig().policy, min_info_gain_m2=1e9)    # nothing is ever worth it
    e = ExploreEnv([MAP], EnvConfig(policy=policy), seed=3)
    obs, _ = e.reset(seed=1)
    assert not obs["mask"].any()
    w = e.config.reward
    obs, r, term, trunc, info = e.step(0)
    assert info["rescues"] >= 1 and info["path_m"] > 0
    # the rescue's entropy gain is not rewarded: only its path and turning are charged
    assert r == pytest.approx(-w.path_per_m * info["path_m"] - w.turn_per_rad * info["turn_rad"]
                              + (w.completion_bonus if info["termination"] == "coverage" else 0.0))


def test_episode_ends_at_the_coverage_target():
    e = ExploreEnv([MAP], EnvConfig(target_coverage=0.8), seed=3)
    obs, _ = e.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(100):
        obs, r, term, trunc, info = e.step(_valid(obs, rng))
        if term or trunc:
            break
    assert term and info["termination"] == "coverage" and info["coverage"] >= 0.8
    assert info["dist_to_95"] is not None and info["dist_to_95"] == pytest.approx(info["total_path_m"])
    with pytest.raises(RuntimeError):
        e.step(0)


def test_truncation_at_the_step_budget():
    e = ExploreEnv([MAP], EnvConfig(max_steps=2), seed=3)
    obs, _ = e.reset(seed=0)
    rng = np.random.default_rng(0)
    obs, *_ = e.step(_valid(obs, rng))
    _, _, term, trunc, info = e.step(_valid(obs, rng))
    assert trunc and not term and info["termination"] == "truncated"


def test_expert_action_points_the_way_the_expert_goes(env):
    obs, _ = env.reset(seed=9)
    for name in ("nearest", "frontier"):
        a = env.expert_action(name)
        assert a is not None and obs["mask"][a] == 1


def test_splits_keep_holdout_and_validation_out_of_training():
    holdout, validation = split_names("holdout"), split_names("validation")
    assert len(holdout) == 60 and len(validation) == 30 and not holdout & validation
    shared = Path(__file__).resolve().parents[2] / "shared" / "maps"
    if not (shared / "dev").is_dir():
        pytest.skip("../shared/maps is not beside this checkout")
    s = map_splits(shared)
    train = {p.stem for p in s["train"]}
    assert not train & holdout and not train & validation
    assert len(s["validation"]) == 30 and len(s["holdout"]) == 60


def test_bench_env_prints_steps_per_second_and_the_parts(tmp_path):
    from conftest import assert_clean_error, run_cli
    out = tmp_path / "env.json"
    proc = run_cli("bench", "env", "--map", str(MAP), "--steps", "20", "--json", str(out))
    assert proc.returncode == 0, proc.stderr[-500:]
    result = json.loads(out.read_text())
    assert result["steps"] >= 20 and result["steps_per_s"] > 0 and result["map"] == MAP.stem
    parts = result["ms_per_step"]
    assert {"follow: map update", "follow: scan2d sensor", "astar", "validity", "observation"} <= set(parts)
    assert parts["follow (motion, footprint, sensing)"] >= parts["follow: map update"]
    assert "steps/s" in proc.stdout
    assert_clean_error(run_cli("bench", "env", "--map", str(tmp_path / "missing.yaml")))


def test_a_goal_explored_on_the_way_ends_the_move_there():
    """As the closed-loop hybrid drops a goal whose information gain fell below its keep level, the env's move
    ends at the scan that explored it; with the option off the same step drives the whole path."""
    rng = np.random.default_rng(5)
    on = ExploreEnv([MAP], EnvConfig(drop_explored_goals=True), seed=3)
    off = ExploreEnv([MAP], EnvConfig(drop_explored_goals=False), seed=3)
    obs_on, _ = on.reset(seed=11)
    obs_off, _ = off.reset(seed=11)
    for _ in range(60):
        assert np.array_equal(obs_on["frame"], obs_off["frame"])      # identical until the first early end
        far = np.nonzero(obs_on["mask"])[0]
        action = int(far[-1]) if far.size and rng.random() < 0.5 else _valid(obs_on, rng)
        obs_on, _, t1, u1, info_on = on.step(action)
        obs_off, _, t2, u2, info_off = off.step(action)
        if info_on["dropped"]:
            assert info_on["path_m"] < info_off["path_m"] - 0.3
            assert info_off["dropped"] == 0
            return
        assert info_on["path_m"] == pytest.approx(info_off["path_m"])
        if t1 or u1 or t2 or u2:
            obs_on, _ = on.reset(seed=12)
            obs_off, _ = off.reset(seed=12)
    pytest.fail("no move ended early in 60 steps")


def test_step_goal_drives_to_a_given_point_under_the_same_rules(env):
    obs, _ = env.reset(seed=4)
    action = int(np.nonzero(obs["mask"])[0][0])
    goal = tuple(env._ep.validity.goals_xy_m[action])
    twin = ExploreEnv([MAP], seed=3)
    twin.reset(seed=4)
    a = env.step(action)
    b = twin.step_goal(goal)
    assert np.array_equal(a[0]["frame"], b[0]["frame"]) and a[1] == pytest.approx(b[1])
    assert a[4]["path_m"] == pytest.approx(b[4]["path_m"]) and b[4]["path_m"] > 0.3
    inside_wall = ExploreEnv([MAP], seed=3)
    inside_wall.reset(seed=4)
    *_, info = inside_wall.step_goal((1e6, 1e6))                 # nowhere the adapter can snap to: invalid
    assert info["invalid"] and info["path_m"] == 0.0


def test_env_ceiling_reports_each_expert_own_and_mapped(cli, tmp_path):
    maps = tmp_path / "maps" / "dev"
    maps.mkdir(parents=True)
    for suffix in (".yaml", ".png"):
        (maps / MAP.with_suffix(suffix).name).write_bytes(MAP.with_suffix(suffix).read_bytes())
    out = tmp_path / "ceiling.json"
    closed = tmp_path / "closed_loop"                          # a bench explore folder's files for the same map
    for name, dist in (("frontier", 40.0), ("nearest", 50.0), ("hybrid", 60.0)):
        (closed / MAP.stem / name).mkdir(parents=True)
        summary = {"map": MAP.stem, "distance_to_target_m": dist}
        (closed / MAP.stem / name / "summary.json").write_text(json.dumps(summary))
    line = assert_clean_error(cli("bench", "env-ceiling", "--maps", str(tmp_path / "maps"), "--closed-loop",
                                  str(closed)))
    assert "not a bench explore folder" in line
    (closed / "sweep.json").write_text("{}")
    model = conv_gru_model(tmp_path / "m.onnx", hidden=8, layout="rings6")
    proc = cli("bench", "env-ceiling", "--layout", "rings6", "--maps", str(tmp_path / "maps"), "--eval-maps", "1",
               "--map-starts", "--closed-loop", str(closed), "--model", str(model), "--json", str(out), timeout=600)
    assert proc.returncode == 0, proc.stderr[-800:]
    doc = json.loads(out.read_text())
    assert doc["map_starts"] is True
    for row in doc["rows"]:
        if row["policy"] in ("frontier", "nearest", "model"):        # the model is paired with hybrid's runs
            env_path = doc["per_map"][row["policy"]][MAP.stem]
            real = {"frontier": 40.0, "nearest": 50.0, "model": 60.0}[row["policy"]]
            assert row["env_over_closed_loop"] == pytest.approx(env_path / real)
        else:
            assert "env_over_closed_loop" not in row
    rows = {r["policy"]: r for r in doc["rows"]}
    assert set(rows) == {"nearest", "nearest@rings6", "frontier", "frontier@rings6", "oracle@rings6", "random",
                         "model"}
    for name in ("nearest", "frontier"):
        own, mapped = rows[name]["median_dist_to_95"], rows[f"{name}@rings6"]["median_dist_to_95"]
        assert own and mapped and rows[f"{name}@rings6"]["paired_over_own"] == pytest.approx(mapped / own)
    assert "frontier@rings6" in proc.stdout and "paired / own goals" in proc.stdout


def test_the_oracle_reads_the_truth_through_the_odom_frame(env):
    from runtime.mapping.mapio import FREE, OCCUPIED, UNKNOWN
    obs, _ = env.reset(seed=6)
    snap = env.snapshot
    view = env._truth_unknown(snap)
    assert view.shape == snap.tri.shape
    iy, ix = snap.geometry.cell_of(*snap.robot_xy_m)
    assert view[iy, ix] == FREE                                 # where the robot stands: free in both
    assert np.all(snap.tri[view == UNKNOWN] != FREE)            # still to reveal: only cells the belief lacks
    assert np.all(view[snap.tri == FREE] != UNKNOWN)
    # the truth, moved into odom by the start pose, agrees with what the belief knows (its walls within a cell of
    # range noise); read through the wrong transform every known-free cell falls outside the truth's free space
    assert np.mean(view[snap.tri == FREE] == FREE) > 0.99
    assert np.mean(view[snap.tri == OCCUPIED] == OCCUPIED) > 0.8
    action = env.oracle_action()
    assert action is not None and obs["mask"][action]
