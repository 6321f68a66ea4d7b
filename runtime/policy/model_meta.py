"""The model file's contract: what an exported ONNX model carries and what the runtime checks before using it.

A model is one self-contained ONNX file with
- inputs ``frame`` (uint8, 1 x 1 x 84 x 84: the observation, unscaled) and ``h_in`` (float32, 1 x H: the GRU
  state), outputs ``q`` (float32, 1 x 81) and ``h_out`` (float32, 1 x H);
- one metadata entry ``hexplore`` (ONNX ``metadata_props``): a JSON document with ``schema`` (this module's
  ``SCHEMA``), ``observation`` (``ObservationSpec.to_dict()``), ``actions`` (``ActionTable.to_dict()``),
  ``hidden_size``, ``network`` (architecture and options), ``training`` (profile, options, env steps, episodes,
  wall time, commit, validation result) -- written by ``export/onnx_export.py``.

``check_metadata`` refuses, with a one-line reason, a document that does not match the observation builder and
action table the runtime would feed it: a model trained on another window, size, encoding or action table would
otherwise run and choose nonsense.
"""
from __future__ import annotations

import json

from .actions import N_ACTIONS, ActionTable
from .observation import ObservationSpec

SCHEMA = 1
META_KEY = "hexplore"
INPUTS = ("frame", "h_in")
OUTPUTS = ("q", "h_out")


class ModelRefused(ValueError):
    """A model that cannot be used here; the message is one line saying why."""


def metadata_document(spec: ObservationSpec, table: ActionTable, hidden_size: int, network: dict,
                      training: dict) -> dict:
    return {"schema": SCHEMA, "observation": spec.to_dict(), "actions": table.to_dict(),
            "hidden_size": int(hidden_size), "inputs": list(INPUTS), "outputs": list(OUTPUTS),
            "n_actions": N_ACTIONS, "network": network, "training": training}


def parse_metadata(props: dict[str, str]) -> dict:
    """The ``hexplore`` document from an ONNX model's custom metadata map."""
    raw = props.get(META_KEY)
    if raw is None:
        raise ModelRefused(f"no '{META_KEY}' metadata (not a hexplore model)")
    try:
        doc = json.loads(raw)
    except ValueError:
        raise ModelRefused(f"'{META_KEY}' metadata is not JSON") from None
    if not isinstance(doc, dict):
        raise ModelRefused(f"'{META_KEY}' metadata is not a JSON object")
    return doc


def check_metadata(doc: dict, spec: ObservationSpec, table: ActionTable) -> None:
    """Raise ModelRefused unless ``doc`` describes a model this observation builder and table can drive."""
    if doc.get("schema") != SCHEMA:
        raise ModelRefused(f"metadata schema {doc.get('schema')!r}, expected {SCHEMA}")
    obs = doc.get("observation")
    if not isinstance(obs, dict):
        raise ModelRefused("metadata has no observation spec")
    mine = spec.to_dict()
    for key, value in mine.items():
        theirs = obs.get(key)
        same = (abs(float(theirs) - float(value)) <= 1e-9 if isinstance(value, float) and
                isinstance(theirs, (int, float)) else theirs == value)
        if not same:
            raise ModelRefused(f"observation {key}: model has {theirs!r}, runtime builds {value!r}")
    actions = doc.get("actions")
    if not isinstance(actions, dict) or not table.same_as(actions):
        layout = actions.get("layout") if isinstance(actions, dict) else None
        raise ModelRefused(f"action table differs: model has layout {layout!r}, runtime uses {table.layout!r}")
    if doc.get("n_actions") != N_ACTIONS:
        raise ModelRefused(f"model has {doc.get('n_actions')!r} actions, expected {N_ACTIONS}")
    if tuple(doc.get("inputs", ())) != INPUTS or tuple(doc.get("outputs", ())) != OUTPUTS:
        raise ModelRefused(f"metadata names inputs {doc.get('inputs')!r} / outputs {doc.get('outputs')!r}, "
                           f"expected {list(INPUTS)} / {list(OUTPUTS)}")
    hidden = doc.get("hidden_size")
    if not isinstance(hidden, int) or hidden < 1:
        raise ModelRefused(f"metadata hidden_size {hidden!r} is not a positive integer")
