"""Which maps the policy trains on, and which choose the model.

- ``holdout``: ``configs/splits/dev_holdout.txt`` (60 dev maps): never trained, tuned or selected on;
- ``validation``: ``configs/splits/dev_validation.txt`` (30 other dev maps): model selection and the training
  curve's evaluation, never trained on;
- ``train``: every other dev map plus the maps of ``train/`` beside ``dev/`` (in this workspace the ~2,000 of
  ``../shared/maps/train``, or whatever ``maps import`` wrote), when present.

The folder is ``--maps DIR`` or ``$HEXPLORE_MAPS``.
"""
from __future__ import annotations

import os
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SPLITS = REPO / "configs" / "splits"
MAPS_ENV = "HEXPLORE_MAPS"      # the maps folder when --maps is not given (this workspace: ../shared/maps)


def default_maps() -> Path | None:
    """``$HEXPLORE_MAPS``; None when unset (the code never guesses a folder outside the package)."""
    value = os.environ.get(MAPS_ENV)
    return Path(value) if value else None


class MapsError(ValueError):
    """No usable maps where the user pointed (one line)."""


def split_names(name: str) -> set[str]:
    path = SPLITS / f"dev_{name}.txt"
    return {line.strip() for line in path.read_text().splitlines() if line.strip() and not line.startswith("#")}


def _yamls(folder: Path) -> list[Path]:
    return sorted(p for p in folder.glob("*.yaml") if p.with_suffix(".png").exists())


def map_splits(maps_dir: str | Path | None = None) -> dict[str, list[Path]]:
    """{train, validation, holdout} map YAML paths. ``maps_dir`` holds ``dev/`` (and optionally ``train/``), or
    is itself a folder of maps (then everything not named in a split file trains)."""
    root = Path(maps_dir) if maps_dir is not None else default_maps()
    if root is None:
        raise MapsError(f"no maps folder: give --maps DIR or set {MAPS_ENV} (a folder holding dev/ and train/, "
                        "or one made by 'hexplore maps import')")
    if not root.is_dir():
        raise MapsError(f"{root}: no such maps folder (give --maps DIR, or make one with 'hexplore maps import')")
    dev_dir = root / "dev" if (root / "dev").is_dir() else root
    dev = _yamls(dev_dir)
    extra = _yamls(root / "train") if (root / "train").is_dir() else []
    holdout, validation = split_names("holdout"), split_names("validation")
    out = {"train": [p for p in dev if p.stem not in holdout and p.stem not in validation] + extra,
           "validation": [p for p in dev if p.stem in validation],
           "holdout": [p for p in dev if p.stem in holdout]}
    if not out["train"]:
        raise MapsError(f"{root}: no map YAML files to train on")
    return out
