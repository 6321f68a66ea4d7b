"""The Q-network and its ONNX export: shapes, parameter counts, parity with torch, the model contract."""
from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import pytest
import torch

from export.network import NetConfig, QNetwork, n_params
from export.onnx_export import TOLERANCE, export_untrained, probe_frames
from runtime.policy.actions import action_table
from runtime.policy.model_meta import META_KEY, ModelRefused, check_metadata, parse_metadata
from runtime.policy.observation import ObservationSpec

REPO = Path(__file__).resolve().parents[1]
torch.set_num_threads(1)


@pytest.mark.parametrize("arch, gru, params", [("small", True, 578_849), ("small", False, 440_993),
                                                ("nature", True, 2_290_161), ("nature", False, 1_719_537)])
def test_shapes_and_parameter_counts(arch, gru, params):
    net = QNetwork(NetConfig(arch, gru=gru)).eval()
    assert n_params(net) == params
    h = net.initial_state(3)
    assert h.shape == (3, 256 if arch == "nature" and gru else 128 if gru else 1)
    with torch.no_grad():
        q, h_out = net(torch.randint(0, 256, (3, 1, 84, 84), dtype=torch.uint8), h)
    assert q.shape == (3, 81) and h_out.shape == h.shape
    if gru:
        assert float(h_out.abs().sum()) > 0        # the GRU state moves with the frame
    else:
        assert float(h_out.abs().sum()) == 0.0


def test_frame_is_scaled_inside_the_model():
    net = QNetwork(NetConfig("small", gru=False)).eval()
    frame = torch.randint(0, 256, (1, 1, 84, 84), dtype=torch.uint8)
    with torch.no_grad():
        a = net(frame, net.initial_state(1))[0]
        b = net(frame.float(), net.initial_state(1))[0]   # not rescaled by the caller: must equal
        c = net(frame.float() / 255.0, net.initial_state(1))[0]
    assert torch.equal(a, b)
    assert not torch.allclose(a, c)


def test_dueling_head_is_value_plus_centred_advantage():
    net = QNetwork(NetConfig("small", gru=False, dueling=True, dropout=0.0)).eval()
    frame = torch.randint(0, 256, (2, 1, 84, 84), dtype=torch.uint8)
    with torch.no_grad():
        q, _ = net(frame, net.initial_state(2))
        x = net.cnn(frame.float() / 255)
        v, adv = net.value(x), net.head(x)
    assert torch.allclose(q.mean(1, keepdim=True), v, atol=1e-6)
    assert torch.allclose(q - v, adv - adv.mean(1, keepdim=True), atol=1e-6)


def test_dropout_only_in_train_mode():
    net = QNetwork(NetConfig("small", dropout=0.5))
    frame = torch.randint(0, 256, (1, 1, 84, 84), dtype=torch.uint8)
    h = net.initial_state(1)
    torch.manual_seed(0)
    net.train()
    t1, t2 = net(frame, h)[0], net(frame, h)[0]
    net.eval()
    e1, e2 = net(frame, h)[0], net(frame, h)[0]
    assert not torch.equal(t1, t2) and torch.equal(e1, e2)


@pytest.mark.parametrize("gru", [True, False])
def test_export_parity_checker_and_metadata(tmp_path, gru):
    result = export_untrained(tmp_path / "m.onnx", layout="grid9x9", seed=3,
                              config=NetConfig("small", gru=gru, dueling=True))
    assert result.max_abs_diff_q <= TOLERANCE and result.max_abs_diff_h <= TOLERANCE
    model = onnx.load(str(result.path))
    onnx.checker.check_model(model, full_check=True)
    assert not list(tmp_path.glob("*.data"))                       # self-contained
    assert [i.name for i in model.graph.input] == ["frame", "h_in"]
    assert [o.name for o in model.graph.output] == ["q", "h_out"]
    assert model.graph.input[0].type.tensor_type.elem_type == onnx.TensorProto.UINT8
    doc = parse_metadata({p.key: p.value for p in model.metadata_props})
    check_metadata(doc, ObservationSpec(), action_table("grid9x9"))
    with pytest.raises(ModelRefused):
        check_metadata(doc, ObservationSpec(), action_table("rings"))
    assert doc["network"]["gru"] is gru and doc["training"]["profile"] == "untrained"
    assert doc["hidden_size"] == (128 if gru else 1)
    # independent parity: onnxruntime against the same seeded torch net, fed back for 5 steps
    torch.manual_seed(3)
    net = QNetwork(NetConfig("small", gru=gru, dueling=True)).eval()
    sess = ort.InferenceSession(str(result.path), providers=["CPUExecutionProvider"])
    h_t, h_o = net.initial_state(1), np.zeros((1, doc["hidden_size"]), np.float32)
    for f in probe_frames(5, seed=9):
        x = f.reshape(1, 1, 84, 84)
        with torch.no_grad():
            q_t, h_t = net(torch.from_numpy(x.copy()), h_t)
        q_o, h_o = sess.run(None, {"frame": x, "h_in": h_o})
        assert np.abs(q_o - q_t.numpy()).max() <= 1e-5
        assert np.abs(h_o - h_t.numpy()).max() <= 1e-5


@pytest.mark.parametrize("gru", [True, False])
def test_runtime_session_loads_the_export(tmp_path, gru):
    from runtime.policy.config import PolicyConfig
    from runtime.policy.session import PolicySession
    result = export_untrained(tmp_path / "m.onnx", layout="polar9", config=NetConfig("small", gru=gru))
    session = PolicySession(result.path, PolicyConfig(layout="polar9"))
    q1, h1 = session.run(probe_frames(1)[0])
    q2, _ = session.run(probe_frames(1)[0])
    assert q1.shape == (81,) and h1.shape == (1, 128 if gru else 1)
    assert np.array_equal(q1, q2) is (not gru)          # the GRU carries state between decisions; none without


def test_shipped_untrained_model_is_valid():
    path = REPO / "runtime" / "models" / "hexplore_untrained.onnx"
    assert path.exists() and path.stat().st_size < 5_000_000
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    doc = json.loads(sess.get_modelmeta().custom_metadata_map[META_KEY])
    check_metadata(doc, ObservationSpec(), action_table(doc["actions"]["layout"]))
    q, h = sess.run(None, {"frame": np.full((1, 1, 84, 84), 127, np.uint8),
                           "h_in": np.zeros((1, doc["hidden_size"]), np.float32)})
    assert q.shape == (1, 81) and np.isfinite(q).all() and h.shape == (1, doc["hidden_size"])


def test_runtime_never_imports_torch():
    offenders = []
    for path in (REPO / "runtime").rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import) else
                     [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            offenders += [f"{path.relative_to(REPO)}: {n}" for n in names if n.split(".")[0] in ("torch", "export")]
    assert not offenders


def test_cli_help_does_not_import_torch():
    code = ("import sys, runtime.cli as c\n"
            "try:\n    c.main(['--help'])\nexcept SystemExit:\n    pass\n"
            "print('TORCH' if 'torch' in sys.modules else 'CLEAN')")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, timeout=60)
    assert out.stdout.strip().endswith("CLEAN"), out.stdout[-300:] + out.stderr[-300:]
    assert "train" in out.stdout and "export" in out.stdout
