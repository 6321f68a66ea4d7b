"""``hexplore bench env``: env steps per second on one core, with a per-part profile (the issue's >= 50 steps/s).

A fixed policy (uniform among the valid actions, seeded) drives whole episodes on one map, by default the median
dev map ``dm_train_img_312`` (or the bundled demo map without ``../shared``); the first episode warms the caches
and the JIT and is not counted.
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from .env import EnvConfig, ExploreEnv
from .env_maps import default_maps

MEDIAN_MAP_NAME = "dev/dm_train_img_312.yaml"     # the median dev map, under $HEXPLORE_MAPS
DEMO_MAP = Path(__file__).resolve().parents[1] / "drivers" / "sim" / "maps" / "dm_train_img_1605_c10.yaml"


def bench_env(map_yaml: Path | None = None, steps: int = 300, seed: int = 0,
              config: EnvConfig | None = None) -> dict:
    median = default_maps() / MEDIAN_MAP_NAME if default_maps() is not None else None
    map_yaml = map_yaml or (median if median is not None and median.exists() else DEMO_MAP)
    env = ExploreEnv([map_yaml], config, seed=seed)
    rng = np.random.default_rng(seed)

    def episode(max_steps: int) -> int:
        obs, _ = env.reset()
        n = 0
        while n < max_steps:
            valid = np.nonzero(obs["mask"])[0]
            obs, _, term, trunc, _ = env.step(int(rng.choice(valid)) if valid.size else 0)
            n += 1
            if term or trunc:
                break
        return n

    episode(10_000)                                      # warm-up: JIT, map cache, observable mask
    env.times = type(env.times)()
    done, episodes = 0, 0
    t0 = time.perf_counter()
    while done < steps:
        done += episode(steps - done)
        episodes += 1
    wall = time.perf_counter() - t0
    table = env.times.table()
    return {"map": map_yaml.stem, "steps": done, "episodes": episodes, "wall_s": round(wall, 3),
            "steps_per_s": round(done / wall, 1),
            "ms_per_step": {k: round(1e3 * v["total_s"] / done, 3) for k, v in table.items()}}


def print_bench(result: dict) -> None:
    print(f"env on {result['map']}: {result['steps_per_s']} steps/s ({result['steps']} steps, "
          f"{result['episodes']} episodes, {result['wall_s']} s, one core)")
    print(f"{'part':40s} ms/step")
    for name, ms in sorted(result["ms_per_step"].items(), key=lambda kv: -kv[1]):
        print(f"{name:40s} {ms:7.3f}")
