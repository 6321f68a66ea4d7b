"""Demonstrations for DQfD: the env driven by its expert explorers (``env.expert_action("nearest" | "frontier")``,
the valid action nearest the expert's goal), recorded into a permanent replay of their own.

The GRU state stored with a demo transition is the online network's own state along the demo trajectory (the
network runs beside the expert), so demo and agent transitions carry the same kind of h_in. Demos are cached in
the run folder (``demos.npz``) keyed by what made them: a resume does not pay for them again.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .replay import Replay


def collect_demos(env, agent, steps: int, experts: tuple[str, ...], replay: Replay, seed: int,
                  progress=None) -> dict:
    """Drive ``env`` with the experts in turn (one episode each, alternating) for ``steps`` env steps."""
    rng = np.random.default_rng(seed)
    stats = {"steps": 0, "episodes": 0, "fallback": 0, "reward": 0.0}
    k = 0
    obs, _ = env.reset(seed=seed)
    h = np.zeros(agent.hidden_size, np.float32)
    while stats["steps"] < steps:
        name = experts[k % len(experts)]
        action = env.expert_action(name)
        _, h_out, _ = agent.act(obs["frame"], obs["mask"], h, 0.0, rng)
        if action is None:          # the expert has nothing to say: any valid action (the env rescues after it)
            valid = np.flatnonzero(obs["mask"])
            action = int(rng.choice(valid)) if valid.size else 0
            stats["fallback"] += 1
        nobs, reward, term, trunc, _ = env.step(action)
        replay.add(obs["frame"], obs["mask"], h, action, reward, term, trunc, nobs["frame"], nobs["mask"], h_out)
        stats["steps"] += 1
        stats["reward"] += reward
        if progress is not None:
            progress(1)
        obs, h = nobs, h_out
        if term or trunc:
            stats["episodes"] += 1
            k += 1
            obs, _ = env.reset()
            h = np.zeros(agent.hidden_size, np.float32)
    replay.cut(obs["frame"], obs["mask"], h)
    return stats


def demo_key(**what) -> str:
    return json.dumps(what, sort_keys=True, default=str)


def save_demos(path: Path, replay: Replay, key: str, stats: dict) -> None:
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez_compressed(tmp, key=np.array(key), stats=np.array(json.dumps(stats)), **replay.state())
    tmp.replace(path)


def load_demos(path: Path, replay: Replay, key: str) -> dict | None:
    """Fill ``replay`` from ``path`` when it was made the same way; None when absent or made otherwise."""
    if not path.exists():
        return None
    try:
        with np.load(path, allow_pickle=False) as z:
            if str(z["key"]) != key:
                return None
            replay.load({name: z[name] for name in ("frames", "masks", "h", "action", "reward", "end",
                                                    "terminated")})
            return json.loads(str(z["stats"]))
    except (OSError, ValueError, KeyError):
        return None
