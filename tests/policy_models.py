"""Small hexplore ONNX models built with ``onnx.helper`` (no torch): the runtime's tests need real onnxruntime
sessions on models whose Q-values they control, before (and independently of) the trained export.

``linear_model``: frame -> Cast float -> Flatten -> MatMul(W) + MatMul(h_in, R) + bias -> q; h_out = tanh(0.5 h_in +
frame_flat @ B). With ``scale=0`` the Q-values are ``bias`` exactly, so a test decides which action the DQN
prefers; the GRU-like state still changes with every frame (h_out depends on it).

``conv_gru_model``: the DQN's real shape (Nature-DQN convolutions 32x8x8/4, 64x4x4/2, 64x3x3/1, a 512 unit layer,
an ONNX GRU of ``hidden`` units, 81 Q-values) with random weights, for latency figures before the trained model
exists.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

from runtime.policy.actions import N_ACTIONS, action_table
from runtime.policy.model_meta import META_KEY, metadata_document
from runtime.policy.observation import ObservationSpec

OPSET = 17


def _meta(hidden: int, window_m: float, layout: str, network: dict, **override) -> str:
    doc = metadata_document(ObservationSpec(window_m=window_m), action_table(layout), hidden, network,
                            {"profile": "test"})
    doc.update(override)
    return json.dumps(doc)


def _save(graph, path: Path, meta: str | None) -> Path:
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)], producer_name="hexplore-tests")
    model.ir_version = 8
    if meta is not None:
        helper.set_model_props(model, {META_KEY: meta})
    onnx.checker.check_model(model)
    path = Path(path)
    path.write_bytes(model.SerializeToString())
    return path


def _init(name: str, array: np.ndarray):
    return numpy_helper.from_array(np.ascontiguousarray(array, np.float32), name)


def linear_model(path, *, hidden: int = 8, bias=None, scale: float = 1e-4, seed: int = 0, window_m: float = 12.6,
                 layout: str = "rings", names=("frame", "h_in", "q", "h_out"), meta: bool = True,
                 frame_size: int = 84, **meta_override) -> Path:
    frame, h_in, q, h_out = names
    rng = np.random.default_rng(seed)
    n = frame_size * frame_size
    bias = np.zeros(N_ACTIONS) if bias is None else np.asarray(bias, np.float64)
    inits = [_init("W", rng.normal(0, 1, (n, N_ACTIONS)) * scale), _init("R", rng.normal(0, 0.1, (hidden, N_ACTIONS))),
             _init("b", bias.reshape(1, N_ACTIONS)), _init("B", rng.normal(0, 1e-4, (n, hidden))),
             _init("half", np.array([0.5]))]
    if scale == 0:
        inits[1] = _init("R", np.zeros((hidden, N_ACTIONS)))
    nodes = [helper.make_node("Cast", [frame], ["f"], to=TensorProto.FLOAT),
             helper.make_node("Flatten", ["f"], ["flat"], axis=1),
             helper.make_node("MatMul", ["flat", "W"], ["qa"]),
             helper.make_node("MatMul", [h_in, "R"], ["qb"]),
             helper.make_node("Add", ["qa", "qb"], ["qc"]),
             helper.make_node("Add", ["qc", "b"], [q]),
             helper.make_node("Mul", [h_in, "half"], ["hh"]),
             helper.make_node("MatMul", ["flat", "B"], ["hf"]),
             helper.make_node("Add", ["hh", "hf"], ["hs"]),
             helper.make_node("Tanh", ["hs"], [h_out])]
    graph = helper.make_graph(
        nodes, "hexplore_linear",
        [helper.make_tensor_value_info(frame, TensorProto.UINT8, [1, 1, frame_size, frame_size]),
         helper.make_tensor_value_info(h_in, TensorProto.FLOAT, [1, hidden])],
        [helper.make_tensor_value_info(q, TensorProto.FLOAT, [1, N_ACTIONS]),
         helper.make_tensor_value_info(h_out, TensorProto.FLOAT, [1, hidden])], inits)
    return _save(graph, path, _meta(hidden, window_m, layout, {"kind": "linear-test"}, **meta_override)
                 if meta else None)


def conv_gru_model(path, *, hidden: int = 256, seed: int = 0, window_m: float = 12.6, layout: str = "rings") -> Path:
    rng = np.random.default_rng(seed)

    def w(*shape):
        fan_in = int(np.prod(shape[1:]))
        return rng.normal(0, 1.0 / np.sqrt(fan_in), shape)

    inits = [_init("inv255", np.array([1 / 255.0])),
             _init("c1w", w(32, 1, 8, 8)), _init("c1b", np.zeros(32)),
             _init("c2w", w(64, 32, 4, 4)), _init("c2b", np.zeros(64)),
             _init("c3w", w(64, 64, 3, 3)), _init("c3b", np.zeros(64)),
             _init("fcw", w(3136, 512).reshape(3136, 512)), _init("fcb", np.zeros(512)),
             _init("gw", w(1, 3 * hidden, 512)), _init("gr", w(1, 3 * hidden, hidden)),
             _init("gb", np.zeros((1, 6 * hidden))),
             _init("qw", w(hidden, N_ACTIONS).reshape(hidden, N_ACTIONS)), _init("qb", np.zeros(N_ACTIONS)),
             numpy_helper.from_array(np.array([1, 1, 512], np.int64), "s_x"),
             numpy_helper.from_array(np.array([1, 1, hidden], np.int64), "s_h"),
             numpy_helper.from_array(np.array([1, hidden], np.int64), "s_out")]
    nodes = [helper.make_node("Cast", ["frame"], ["f"], to=TensorProto.FLOAT),
             helper.make_node("Mul", ["f", "inv255"], ["x0"]),
             helper.make_node("Conv", ["x0", "c1w", "c1b"], ["x1"], strides=[4, 4]),
             helper.make_node("Relu", ["x1"], ["r1"]),
             helper.make_node("Conv", ["r1", "c2w", "c2b"], ["x2"], strides=[2, 2]),
             helper.make_node("Relu", ["x2"], ["r2"]),
             helper.make_node("Conv", ["r2", "c3w", "c3b"], ["x3"], strides=[1, 1]),
             helper.make_node("Relu", ["x3"], ["r3"]),
             helper.make_node("Flatten", ["r3"], ["fl"], axis=1),
             helper.make_node("Gemm", ["fl", "fcw", "fcb"], ["fc"]),
             helper.make_node("Relu", ["fc"], ["rf"]),
             helper.make_node("Reshape", ["rf", "s_x"], ["seq"]),
             helper.make_node("Reshape", ["h_in", "s_h"], ["h0"]),
             helper.make_node("GRU", ["seq", "gw", "gr", "gb", "", "h0"], ["", "hy"], hidden_size=hidden,
                              linear_before_reset=1),
             helper.make_node("Reshape", ["hy", "s_out"], ["h_out"]),
             helper.make_node("Gemm", ["h_out", "qw", "qb"], ["q"])]
    graph = helper.make_graph(
        nodes, "hexplore_conv_gru",
        [helper.make_tensor_value_info("frame", TensorProto.UINT8, [1, 1, 84, 84]),
         helper.make_tensor_value_info("h_in", TensorProto.FLOAT, [1, hidden])],
        [helper.make_tensor_value_info("q", TensorProto.FLOAT, [1, N_ACTIONS]),
         helper.make_tensor_value_info("h_out", TensorProto.FLOAT, [1, hidden])], inits)
    return _save(graph, path, _meta(hidden, window_m, layout, {"kind": "conv-gru-test"}))
