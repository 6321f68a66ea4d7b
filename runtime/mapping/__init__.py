"""Mapping: 3-D -> 2-D projection, the log-odds grid (full | semi), entropy, the inflated planning grid,
reachability and the map stage. See ``stage.py`` for the pipeline."""
from __future__ import annotations

import importlib

# Lazy re-exports, so importing runtime.mapping.mapio does not pull in numba.
_EXPORTS = {
    "snapshot_from_tri": "layers",
    "MappingConfig": "config",
    "MapStage": "stage",
    "PoseBuffer": "pose_buffer",
    "warm_up": "warm",
}


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(f"{__name__}.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
