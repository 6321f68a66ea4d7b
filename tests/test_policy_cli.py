"""The learned explorers through the real CLI: ``--model`` on ``hexplore sim`` / ``bench explore``, a model that
``dqn`` cannot use ends the command in one line, ``hybrid`` without one runs frontier-only and says so, and
summary.json carries the per-source counts, decision times and the model's hash."""
from __future__ import annotations

import hashlib
import json

import numpy as np
import pytest

from tests.conftest import REPO, assert_clean_error
from tests.policy_models import linear_model

DEMO = REPO / "drivers" / "sim" / "maps" / "dm_train_img_1605_c10.yaml"


@pytest.fixture
def junk(tmp_path):
    path = tmp_path / "junk.onnx"
    path.write_bytes(np.random.default_rng(1).integers(0, 256, 2048, dtype=np.uint8).tobytes())
    return path


def test_dqn_on_a_junk_model_exits_non_zero_in_one_line(cli, junk, tmp_path):
    line = assert_clean_error(cli("sim", "--map", str(DEMO), "--explorer", "dqn", "--model", str(junk)))
    assert "dqn" in line and "junk.onnx" in line and "not a usable ONNX model" in line
    line = assert_clean_error(cli("sim", "--map", str(DEMO), "--explorer", "dqn", "--model",
                                  str(tmp_path / "absent.onnx")))
    assert "absent.onnx: no such model file" in line
    mismatched = linear_model(tmp_path / "grid.onnx", layout="grid9x9")
    line = assert_clean_error(cli("bench", "explore", "--maps", str(DEMO), "--explorer", "dqn", "--model",
                                  str(mismatched), "--out", str(tmp_path / "out")))
    assert "action table differs" in line
    assert not (tmp_path / "out").exists()                        # refused before any run


def test_hybrid_summary_counts_goals_by_source_and_names_the_model(cli, tmp_path):
    model = linear_model(tmp_path / "m.onnx", seed=3)
    out = tmp_path / "run"
    proc = cli("sim", "--map", str(DEMO), "--sensor", "scan2d", "--explorer", "hybrid", "--model", str(model),
               "--max-sim-s", "25", "--out", str(out))
    assert proc.returncode == 0, proc.stderr[-800:]
    s = json.loads((out / "summary.json").read_text())
    assert s["explorer"] == "hybrid"
    assert s["model_sha256"] == hashlib.sha256(model.read_bytes()).hexdigest()
    assert s["dqn_goals"] >= 1 and s["rescues"] >= 0
    by = s["decision_ms_by_source"]
    assert by["dqn"]["n"] == s["dqn_goals"] and 0 < by["dqn"]["p50"] <= by["dqn"]["p99"]
    assert by.get("rescue", {"n": 0})["n"] == s["rescues"]
    done = s["details"]["events"].get("exploration_done", 0)
    assert sum(v["n"] for v in by.values()) == s["decisions"] - done      # every goal-producing call, by source
    keys = list(s)
    assert keys.index("dqn_goals") == keys.index("rescues") + 1      # in the summary's documented order
    assert "model_refused" not in s["details"]["events"]


def test_hybrid_on_a_junk_model_runs_frontier_only_with_an_event(cli, junk, tmp_path):
    out = tmp_path / "run"
    proc = cli("sim", "--map", str(DEMO), "--sensor", "scan2d", "--explorer", "hybrid", "--model", str(junk),
               "--max-sim-s", "8", "--out", str(out))
    assert proc.returncode == 0, proc.stderr[-800:]
    s = json.loads((out / "summary.json").read_text())
    assert s["details"]["events"].get("model_refused") == 1
    assert s["dqn_goals"] == 0 and s["rescues"] >= 1 and s["model_sha256"] is None
    assert set(s["decision_ms_by_source"]) == {"rescue"}
    assert s["details"]["rescue_reasons"] == {"no_model": s["rescues"]}


def test_frontier_keeps_its_rescue_count(cli, tmp_path):
    out = tmp_path / "run"
    proc = cli("sim", "--map", str(DEMO), "--explorer", "frontier", "--sensor", "scan2d", "--max-sim-s", "8",
               "--out", str(out))
    assert proc.returncode == 0, proc.stderr[-800:]
    s = json.loads((out / "summary.json").read_text())
    assert s["dqn_goals"] == 0 and s["rescues"] >= 1 and s["model_sha256"] is None
    assert set(s["decision_ms_by_source"]) == {"frontier"} and s["decision_ms_by_source"]["frontier"]["n"] == \
        s["rescues"]
