"""The ONNX session on real onnxruntime sessions: it runs and carries the GRU state, and it refuses missing,
corrupt and mismatched models with one line naming the file."""
from __future__ import annotations

import numpy as np
import pytest

from runtime.policy.config import PolicyConfig
from runtime.policy.model_meta import ModelRefused
from runtime.policy.session import CPU, PolicySession, choose_providers
from tests.policy_models import linear_model


def _refusal(path, config=None) -> str:
    with pytest.raises(ModelRefused) as info:
        PolicySession(path, config or PolicyConfig())
    message = str(info.value)
    assert "\n" not in message and str(path) in message and len(message) < 300
    return message


def test_runs_and_carries_the_gru_state(tmp_path):
    bias = np.arange(81, dtype=np.float64)
    session = PolicySession(linear_model(tmp_path / "m.onnx", bias=bias, scale=0.0, hidden=6), PolicyConfig())
    assert session.hidden_size == 6 and session.providers[-1] == CPU
    assert np.all(session.h == 0)                              # the trial run on load leaves no state behind
    frame = np.full((84, 84), 255, np.uint8)
    q, h1 = session.run(frame)
    assert q.shape == (81,) and q.dtype == np.float32
    np.testing.assert_allclose(q, bias, atol=1e-5)             # scale 0: the Q-values are the bias
    assert h1.shape == (1, 6) and np.any(h1 != 0)
    _, h2 = session.run(frame)
    assert not np.allclose(h1, h2)                             # the state moved on (0.5 h + input)
    np.testing.assert_allclose(session.h, h2)
    _, h_again = session.run(frame, np.zeros((1, 6), np.float32))
    np.testing.assert_allclose(h_again, h1, atol=1e-6)         # an explicit state is used as given
    session.reset()
    assert np.all(session.h == 0)
    np.testing.assert_allclose(session.run(frame)[1], h1, atol=1e-6)


def test_providers_are_filtered_and_cpu_is_last():
    assert choose_providers(("TensorrtExecutionProvider", "CUDAExecutionProvider", CPU), [CPU]) == [CPU]
    assert choose_providers(("CUDAExecutionProvider",), ["CUDAExecutionProvider", CPU]) == \
        ["CUDAExecutionProvider", CPU]
    assert choose_providers((), ["AzureExecutionProvider", CPU]) == [CPU]


def test_missing_file_is_refused(tmp_path):
    assert "no such model file" in _refusal(tmp_path / "nope.onnx")


def test_random_bytes_are_refused(tmp_path):
    junk = tmp_path / "junk.onnx"
    junk.write_bytes(np.random.default_rng(0).integers(0, 256, 4096, dtype=np.uint8).tobytes())
    assert "not a usable ONNX model" in _refusal(junk)


def test_a_model_without_hexplore_metadata_is_refused(tmp_path):
    assert "no 'hexplore' metadata" in _refusal(linear_model(tmp_path / "m.onnx", meta=False))


@pytest.mark.parametrize("kwargs, says", [
    ({"window_m": 9.0}, "observation window_m: model has 9.0, runtime builds 12.6"),
    ({"layout": "grid9x9"}, "action table differs: model has layout 'grid9x9', runtime uses 'rings'"),
    ({"schema": 7}, "metadata schema 7"),
    ({"hidden_size": 0}, "hidden_size"),
])
def test_mismatched_metadata_is_refused(tmp_path, kwargs, says):
    assert says in _refusal(linear_model(tmp_path / "m.onnx", **kwargs))


def test_the_runtime_configuration_decides_what_matches(tmp_path):
    """A grid9x9 model on a window of 9 m is fine for a runtime configured so, refused by the default one."""
    path = linear_model(tmp_path / "m.onnx", window_m=9.0, layout="grid9x9")
    PolicySession(path, PolicyConfig(window_m=9.0, layout="grid9x9"))
    _refusal(path)


@pytest.mark.parametrize("names, says", [
    (("image", "h_in", "q", "h_out"), "graph inputs"),
    (("frame", "state", "q", "h_out"), "graph inputs"),
    (("frame", "h_in", "values", "h_out"), "graph outputs"),
])
def test_wrong_graph_names_are_refused(tmp_path, names, says):
    """The metadata says frame / h_in -> q / h_out; the graph itself must agree."""
    assert says in _refusal(linear_model(tmp_path / "m.onnx", names=names))


def test_wrong_frame_size_and_hidden_size_are_refused(tmp_path):
    assert "frame has shape [1, 1, 64, 64]" in _refusal(linear_model(tmp_path / "a.onnx", frame_size=64))
    # metadata promises 16 state units, the graph has 8
    assert "h_in has shape [1, 8], expected [1, 16]" in _refusal(linear_model(tmp_path / "b.onnx", hidden_size=16))
