"""``hexplore bench env-ceiling``: what an action layout costs before any learning, in the training env.

On the validation maps, from the same seeded starts as the trainer's evaluation (so the numbers sit beside
``eval_log.csv``), each expert explorer drives the env twice: to its own goals (``env.step_goal``) and through the
layout, its goal mapped to the nearest valid action (``env.expert_action``, what the demonstrations record).
Uniform random valid actions give the floor; ``oracle@layout`` (``env.oracle_action``, a teacher that reads the
truth) shows what the window allows a policy that knew the building. A layout whose mapped experts lose to their
own goals caps what a policy choosing among its actions can reach; the paired ratio (mapped / own, same map and
start) says by how much.

``map_starts`` starts every episode at the map's own start pose instead (as ``bench explore`` does), and
``closed_loop`` (a ``bench explore`` folder of the same maps) pairs each expert's own-goal paths with its
closed-loop ones: how far the env's idealised motion and sensing sit from the real controller's. ``model`` (an ONNX
policy) is the env's ``hybrid`` (the rescue fires when no action is valid) and is paired with the folder's
``hybrid`` runs.
"""
from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from .env import EnvConfig, ExploreEnv
from .env_maps import map_splits

EXPERTS = ("nearest", "frontier")


def run_policy(env: ExploreEnv, maps: list[Path], seed: int, policy: str, session=None) -> dict[str, float | None]:
    """{map stem: path to 95 % or None} for one policy: ``EXPERT`` (own goals), ``EXPERT@layout``, ``random``, or
    ``model`` (``session``, a ``PolicySession``: its best-Q valid action, the GRU state carried through the run)."""
    rng = np.random.default_rng(0)
    name, _, mapped = policy.partition("@")
    out = {}
    for i, path in enumerate(maps):
        obs, info = env.reset(seed=seed * 7919 + i, options={"map": path})     # the trainer's evaluation starts
        done = False
        if session is not None:
            session.reset()
        while not done:
            goal = action = None
            if policy == "model":
                q, _ = session.run(obs["frame"][0])
                valid = obs["mask"].astype(bool)
                action = int(np.argmax(np.where(valid, q, -np.inf))) if valid.any() else 0
            elif policy == "random" or mapped:
                action = env.expert_action(name) if mapped else None
            else:
                goal = env.expert_goal(name)
            if goal is not None:
                obs, _, term, trunc, info = env.step_goal(goal)
            else:
                if action is None:             # random, or the expert has nothing to say: any valid action
                    valid = np.flatnonzero(obs["mask"])
                    action = int(rng.choice(valid)) if valid.size else 0
                obs, _, term, trunc, info = env.step(action)
            done = term or trunc
        out[info["map"]] = info["dist_to_95"]
    return out


def closed_loop_paths(folder: Path, explorer: str) -> dict[str, float | None]:
    """{map stem: distance to the target} of ``explorer``'s runs in a ``bench explore`` folder."""
    out = {}
    for path in Path(folder).glob(f"*/{explorer}/summary.json"):
        s = json.loads(path.read_text())
        out[s["map"]] = s["distance_to_target_m"]
    return out


def env_ceiling(layout: str, maps_dir: Path | None = None, eval_maps: int = 30, seed: int = 0,
                config: EnvConfig | None = None, progress=print, closed_loop: Path | None = None,
                session=None) -> dict:
    splits = map_splits(maps_dir)
    maps = (splits["validation"] or splits["train"])[:eval_maps]
    cfg = config or EnvConfig(layout=layout)
    env = ExploreEnv(maps, cfg, seed=seed + 99)           # the trainer's evaluation env seed
    policies = [p for e in EXPERTS for p in (e, f"{e}@{layout}")] + [f"oracle@{layout}", "random"]
    policies += ["model"] if session is not None else []
    results, rows = {}, []
    for policy in policies:
        t0 = time.perf_counter()
        results[policy] = run_policy(env, maps, seed, policy, session)
        rows.append(_row(policy, results[policy], results.get(policy.split("@")[0]) if "@" in policy else None,
                         time.perf_counter() - t0))
        if closed_loop is not None and "@" not in policy and policy != "random":
            real = closed_loop_paths(closed_loop, "hybrid" if policy == "model" else policy)
            ratios = [results[policy][m] / real[m] for m in results[policy] if results[policy][m] and real.get(m)]
            rows[-1]["env_over_closed_loop"] = float(np.median(ratios)) if ratios else None
            rows[-1]["closed_loop_pairs"] = len(ratios)
        if progress is not None:
            progress(format_row(rows[-1]))
    return {"layout": layout, "maps": len(maps), "seed": seed, "drop_explored_goals": cfg.drop_explored_goals,
            "map_starts": not cfg.random_start, "rows": rows, "per_map": results}


def _row(policy: str, result: dict, own: dict | None, wall_s: float) -> dict:
    reached = [d for d in result.values() if d is not None]
    ratios = [result[m] / own[m] for m in result if own and result[m] and own.get(m)]
    return {"policy": policy, "reached": len(reached), "maps": len(result),
            "median_dist_to_95": float(np.median(reached)) if reached else None,
            "paired_over_own": float(np.median(ratios)) if ratios else None, "wall_s": round(wall_s, 1)}


def format_row(row: dict) -> str:
    med = "-" if row["median_dist_to_95"] is None else f"{row['median_dist_to_95']:.1f} m"
    ratio = "" if row["paired_over_own"] is None else f", paired / own goals {row['paired_over_own']:.3f}"
    if row.get("env_over_closed_loop") is not None:
        ratio += f", env / closed loop {row['env_over_closed_loop']:.3f} ({row['closed_loop_pairs']} maps)"
    return (f"{row['policy']:<22} reached 95 % {row['reached']}/{row['maps']}, median path {med}{ratio} "
            f"({row['wall_s']:.0f} s)")
