"""Timing helpers for the learned explorers in ``hexplore bench latency`` (the command calls these; they print
nothing). The wall clock is read here, in the app layer, never inside a stage.

- ``decision_ms``: the DQN's side of one decision, ``PolicyExplorer.dqn_choice``: observation -> ONNX -> the
  81 actions' validity (information gain included) -> the best valid action through the goal adapter. The rescue
  is not in it (it is timed as ``rescue_ms``).
- ``policy_onnx_ms``: ``PolicySession.run`` alone on the scene's observation.
- ``validity_ms``: ``action_validity`` alone; ``observation_ms``: ``ObservationBuilder.from_snapshot`` alone.

Each helper warms up first (numba kernels, onnxruntime's first runs, caches) and times ``reps`` calls.
"""
from __future__ import annotations

import dataclasses
import time
from typing import Callable

import numpy as np

from runtime.explore.config import ExploreConfig
from runtime.mapping.snapshot import MapSnapshot
from runtime.policy.explorer import PolicyExplorer
from runtime.policy.validity import action_validity
from runtime.policy.validity import warm_up as warm_up_validity

CPU_ONLY = ("CPUExecutionProvider",)


def _times(fn: Callable[[], object], reps: int, warmup: int) -> np.ndarray:
    for _ in range(warmup):
        fn()
    out = np.empty(reps)
    for k in range(reps):
        t0 = time.perf_counter()
        fn()
        out[k] = (time.perf_counter() - t0) * 1e3
    return out


def bench_validity(snapshot: MapSnapshot, reps: int = 200, warmup: int = 20,
                   config: ExploreConfig | None = None) -> dict[str, np.ndarray]:
    """{"validity_ms", "observation_ms"}: the parts that need no model."""
    from runtime.policy.actions import action_table
    from runtime.policy.observation import ObservationBuilder, ObservationSpec
    policy = (config or ExploreConfig()).policy
    warm_up_validity()
    table = action_table(policy.layout)
    builder = ObservationBuilder(ObservationSpec(window_m=policy.window_m))
    return {"validity_ms": _times(lambda: action_validity(snapshot, table, policy), reps, warmup),
            "observation_ms": _times(lambda: builder.from_snapshot(snapshot), reps, warmup)}


def bench_policy(snapshot: MapSnapshot, reps: int = 200, warmup: int = 20, config: ExploreConfig | None = None,
                 model_path: str | None = None) -> dict[str, np.ndarray]:
    """{"decision_ms", "policy_onnx_ms"} on one thread with the CPU provider. Raises ``ModelRefused`` when the
    model cannot be used."""
    config = config or ExploreConfig()
    policy = dataclasses.replace(config.policy, providers=CPU_ONLY, intra_op_threads=1,
                                 model_path=model_path if model_path is not None else config.policy.model_path)
    explorer = PolicyExplorer(dataclasses.replace(config, policy=policy), 0, name="dqn", hybrid=False)
    frame = explorer.builder.from_snapshot(snapshot)
    session = explorer.session
    warm_up_validity()
    return {"decision_ms": _times(lambda: explorer.dqn_choice(snapshot), reps, warmup),
            "policy_onnx_ms": _times(lambda: session.run(frame), reps, warmup)}
