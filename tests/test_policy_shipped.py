"""The shipped model: it loads as the runtime's default, says how it was made, and drives the lock-step simulator
through a small map with the paper's hybrid explorer."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from drivers.sim.harness.lockstep import LockstepSim, RunSpec
from drivers.sim.sim_config import SimSensorConfig
from runtime.policy.actions import action_table
from runtime.policy.config import PolicyConfig
from runtime.policy.observation import ObservationSpec
from runtime.policy.session import DEFAULT_MODEL, PolicySession
from runtime.settings import Settings

DEMO_MAP = Path(__file__).resolve().parents[1] / "drivers" / "sim" / "maps" / "dm_train_img_1605_c10.yaml"


def test_the_shipped_model_loads_and_says_how_it_was_made():
    config = PolicyConfig()
    session = PolicySession(DEFAULT_MODEL, config, ObservationSpec(window_m=config.window_m),
                            action_table(config.layout))
    meta = session.metadata
    training = meta["training"]
    assert training["profile"] == "budget" and training["env_steps"] > 10_000
    assert training["options"]["demos"] and training["options"]["masked_targets"]
    assert meta["network"]["gru"] and meta["hidden_size"] == 128
    q, h = session.run(np.full((84, 84), 127, np.uint8))
    assert q.shape == (81,) and np.all(np.isfinite(q)) and np.any(h != 0)


def test_the_shipped_model_explores_a_small_map_in_closed_loop():
    spec = RunSpec(map_yaml=DEMO_MAP, explorer="hybrid", seed=7, max_sim_s=600.0)
    result = LockstepSim(spec, Settings(), SimSensorConfig(sensor="scan2d")).run()
    explorer = result.runtime.autonomy.explorer
    assert explorer.refused is None and explorer.model_path == str(DEFAULT_MODEL)
    assert result.curve[-1][1] >= 0.90, result.curve[-1]
    assert result.collisions == 0
    assert explorer.dqn_goals >= 1 and explorer.dqn_goals >= explorer.rescues    # the DQN does the work here
