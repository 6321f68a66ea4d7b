"""Goal choosers behind one interface, by name: ``frontier`` (ours: the paper's frontier rescue alone),
``explore-lite``, ``nearest`` and ``rrt`` (the baselines, faithful to their originals); others plug in through
``base.BUILTIN`` or the ``hexplore.explorers`` entry points. See ``base.py`` for the interface.

    explorer = make_explorer("frontier", load_explore_config("configs/bench.toml"), rng_seed=0)
    decision = explorer.step(snapshot, now_s, travelled_m)     # Goal | Done | None (keep / wait)
    explorer.report(goal, "reached" | "failed" | "preempted")
"""
from __future__ import annotations

from .base import OUTCOMES, Considered, Explorer, UnknownExplorer, explorer_names, make_explorer
from .config import ExploreConfig, explore_config_from_toml, load_explore_config


def warm_up() -> float:
    """Compile (or load from numba's cache) every explorer kernel; returns seconds (see warmup.py)."""
    from .warmup import warm_up as run
    return run()


__all__ = ["OUTCOMES", "Considered", "Explorer", "UnknownExplorer", "explorer_names", "make_explorer",
           "ExploreConfig", "explore_config_from_toml", "load_explore_config", "warm_up"]
