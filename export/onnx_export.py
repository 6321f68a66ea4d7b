"""Export a Q-network to the model file the runtime loads (``runtime/policy/model_meta.py`` is the contract).

One self-contained ONNX file: the legacy TorchScript exporter (``dynamo=False``) needs only ``onnx``, writes the
weights inline (the dynamo exporter defaults to a side ``.onnx.data`` file, which a copied model would lose) and
produces the same native ``GRU`` op (see ../shared/docs/stack-measurements.md). Opset 17: onnxruntime >= 1.13
runs it, so an older JetPack's onnxruntime still loads the file.

Every export is verified before it is reported: ``onnx.checker.check_model``, the metadata through the runtime's
own ``check_metadata``, and onnxruntime against torch (eval mode) on recorded observations stepped as a sequence,
``h_out`` fed back as ``h_in`` (the way the runtime will drive it). A model that disagrees by more than
``TOLERANCE`` is not written.
"""
from __future__ import annotations

import io
import json
import subprocess
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from runtime.policy.actions import action_table
from runtime.policy.model_meta import INPUTS, META_KEY, OUTPUTS, check_metadata, metadata_document
from runtime.policy.observation import ObservationSpec

from .network import FRAME, NetConfig, QNetwork

OPSET = 17
TOLERANCE = 1e-5


class ExportError(ValueError):
    """The export failed a check; the message is one line."""


@dataclass(frozen=True)
class ExportResult:
    path: Path
    bytes: int
    max_abs_diff_q: float
    max_abs_diff_h: float
    steps_checked: int

    def line(self) -> str:
        return (f"{self.path}: {self.bytes / 1e6:.2f} MB, onnx.checker ok, metadata ok, onnxruntime vs torch over "
                f"{self.steps_checked} steps: max |dq| {self.max_abs_diff_q:.2e}, max |dh| {self.max_abs_diff_h:.2e}")


def git_commit() -> str:
    try:
        out = subprocess.run(["git", "rev-parse", "--short=12", "HEAD"], capture_output=True, text=True, timeout=5,
                             cwd=Path(__file__).resolve().parent)
        return out.stdout.strip() if out.returncode == 0 else ""
    except (OSError, subprocess.SubprocessError):
        return ""


def probe_frames(n: int = 8, seed: int = 0) -> np.ndarray:
    """Observation-like frames (free / unknown / occupied blobs plus the robot mark) when none were recorded."""
    rng = np.random.default_rng(seed)
    out = np.full((n, FRAME, FRAME), 127, np.uint8)
    yy, xx = np.mgrid[:FRAME, :FRAME]
    for i in range(n):
        for _ in range(6):
            cy, cx, r = rng.integers(0, FRAME, 2).tolist() + [int(rng.integers(5, 25))]
            out[i][(yy - cy) ** 2 + (xx - cx) ** 2 < r * r] = 255
        out[i][rng.random((FRAME, FRAME)) < 0.03] = 0
        out[i][(yy - 41.5) ** 2 + (xx - 41.5) ** 2 <= 4] = 80
    return out


def export_onnx(net: QNetwork, path: Path, *, spec: ObservationSpec, layout: str, training: dict,
                frames: np.ndarray | None = None) -> ExportResult:
    """Write ``net`` (a copy, eval mode, CPU) to ``path`` with its metadata; check it; return what was checked."""
    import onnx
    import onnxruntime as ort

    cfg: NetConfig = net.config
    model = QNetwork(cfg)
    model.load_state_dict({k: v.detach().cpu() for k, v in net.state_dict().items()})
    model.eval()
    table = action_table(layout)
    doc = metadata_document(spec, table, cfg.hidden_size, {**cfg.to_dict(), "opset": OPSET}, training)
    check_metadata(doc, spec, table)
    frame0 = torch.zeros(1, 1, FRAME, FRAME, dtype=torch.uint8)
    h0 = model.initial_state(1)
    buf = io.BytesIO()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(model, (frame0, h0), buf, dynamo=False, opset_version=OPSET, input_names=list(INPUTS),
                          output_names=list(OUTPUTS), do_constant_folding=True)
    proto = onnx.load_from_string(buf.getvalue())
    del proto.metadata_props[:]
    entry = proto.metadata_props.add()
    entry.key, entry.value = META_KEY, json.dumps(doc, sort_keys=True)
    onnx.checker.check_model(proto, full_check=True)
    data = proto.SerializeToString()
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = opts.inter_op_num_threads = 1
    sess = ort.InferenceSession(data, opts, providers=["CPUExecutionProvider"])
    check_metadata(json.loads(sess.get_modelmeta().custom_metadata_map[META_KEY]), spec, table)
    frames = probe_frames() if frames is None or len(frames) == 0 else np.asarray(frames, np.uint8)
    dq = dh = 0.0
    h_t, h_o = h0, h0.numpy()
    with torch.no_grad():
        for f in frames:
            x = f.reshape(1, 1, FRAME, FRAME)
            q_t, h_t = model(torch.from_numpy(x.copy()), h_t)
            q_o, h_o = sess.run(list(OUTPUTS), {"frame": x, "h_in": h_o.astype(np.float32)})
            dq = max(dq, float(np.abs(q_o - q_t.numpy()).max()))
            dh = max(dh, float(np.abs(h_o - h_t.numpy()).max()))
    if not dq <= TOLERANCE or not dh <= TOLERANCE:
        raise ExportError(f"onnxruntime disagrees with torch: max |dq| {dq:.2e}, |dh| {dh:.2e} > {TOLERANCE:g}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(data)
    tmp.replace(path)
    return ExportResult(path, len(data), dq, dh, len(frames))


def export_untrained(path: Path, layout: str = "rings", seed: int = 0, config: NetConfig = NetConfig("small"),
                     spec: ObservationSpec = ObservationSpec()) -> ExportResult:
    """The same network with random weights: lets the runtime's dqn/hybrid explorers and the packaging be tested
    before a trained model exists. The metadata says ``"profile": "untrained"`` so nobody mistakes it."""
    torch.manual_seed(seed)
    net = QNetwork(config)
    training = {"profile": "untrained", "seed": seed, "options": {}, "env_steps": 0, "episodes": 0, "updates": 0,
                "wall_s": 0.0, "commit": git_commit(), "validation": None}
    return export_onnx(net, path, spec=spec, layout=layout, training=training)


def export_checkpoint(checkpoint: Path, out: Path, which: str = "online") -> ExportResult:
    """Export a training checkpoint (``export/trainer.py`` writes them) with its training record."""
    from .trainer import load_checkpoint
    ck = load_checkpoint(checkpoint)
    net = QNetwork(NetConfig(**ck["net_config"]))
    net.load_state_dict(ck["online"])
    meta = ck["meta"]
    counters = ck["counters"]
    training = {"profile": meta["profile"], "options": meta["options"], "seed": meta["seed"],
                "env_steps": counters["env_steps"], "episodes": counters["episodes"],
                "updates": counters["updates"], "wall_s": round(counters["wall_s"], 1),
                "commit": meta.get("commit") or git_commit(), "validation": ck.get("validation"),
                "maps": meta.get("maps", {}), "env": meta.get("env", {}), "checkpoint": Path(checkpoint).name}
    spec = ObservationSpec(**meta["observation"])
    return export_onnx(net, out, spec=spec, layout=meta["layout"], training=training, frames=ck.get("probe_frames"))


def onnx_latency_ms(path: Path, runs: int = 300) -> dict:
    """Batch-1 onnxruntime latency (one intra-op thread, the runtime's setting), state fed back: p50 and min ms."""
    import time

    import onnxruntime as ort
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = opts.inter_op_num_threads = 1
    sess = ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
    hidden = sess.get_inputs()[1].shape[1]
    frames = probe_frames(8)
    h = np.zeros((1, hidden), np.float32)
    times = []
    for i in range(runs + 30):
        t = time.perf_counter()
        _, h = sess.run(list(OUTPUTS), {"frame": frames[i % 8].reshape(1, 1, FRAME, FRAME), "h_in": h})
        times.append(time.perf_counter() - t)
    times = sorted(times[30:])
    return {"onnx_b1_ms": 1e3 * times[len(times) // 2], "onnx_b1_min_ms": 1e3 * times[0]}
