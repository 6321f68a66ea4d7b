"""The DQN's ONNX session: one model file, checked against what this runtime would feed it, then run once per
decision with the GRU state carried between calls.

Loading refuses (``ModelRefused``, one line naming the file) a model that
- is missing, unreadable or not ONNX (corrupt bytes),
- carries no ``hexplore`` metadata, or metadata for another observation window / encoding / action table
  (``model_meta.check_metadata`` against ``ObservationSpec(window_m=config.window_m)`` and
  ``action_table(config.layout)``),
- has graph inputs or outputs other than ``frame`` (uint8, 1 x 1 x 84 x 84), ``h_in`` (float32, 1 x H) ->
  ``q`` (float32, 1 x 81), ``h_out`` (float32, 1 x H), H the metadata's ``hidden_size``: the metadata is written by
  the exporter and could disagree with the graph it sits in, so the graph is checked too;
- fails or returns other shapes / non-finite values on one trial run on a blank frame (which also pays
  onnxruntime's first-run cost before any real decision: the session is warm when the constructor returns).

Execution providers are ``config.providers`` filtered to the ones this onnxruntime build has, CPU always last;
``intra_op_threads`` from the config (one by default: the other core runs the loops) and one inter-op thread.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .actions import N_ACTIONS, ActionTable, action_table
from .config import PolicyConfig
from .model_meta import INPUTS, OUTPUTS, ModelRefused, check_metadata, parse_metadata
from .observation import ObservationSpec

MODELS_DIR = Path(__file__).resolve().parents[1] / "models"
DEFAULT_MODEL = MODELS_DIR / "hexplore_dqn.onnx"
UNTRAINED_MODEL = MODELS_DIR / "hexplore_untrained.onnx"
CPU = "CPUExecutionProvider"


def model_file(config: PolicyConfig, default: Path = DEFAULT_MODEL) -> Path:
    """The model a config names (``model_path``; "" = the shipped default)."""
    return Path(config.model_path) if config.model_path else default


def one_line(text: str, limit: int = 160) -> str:
    line = " ".join(str(text).split())
    return line if len(line) <= limit else line[: limit - 3] + "..."


def choose_providers(wanted: tuple[str, ...], available: list[str]) -> list[str]:
    """``wanted`` in order, those ``available`` only, CPU always present and last."""
    out = [p for p in wanted if p in available and p != CPU]
    return out + [CPU]


class PolicySession:
    """``q, h = session.run(frame, h)``: Q-values (81,) float32 and the next GRU state (1, H) float32.

    ``run(frame)`` without ``h`` uses (and ``run`` always updates) the session's own state ``self.h``; ``reset()``
    zeroes it (the start of a run). The input buffers are allocated once and reused."""

    def __init__(self, path: str | Path, config: PolicyConfig | None = None, spec: ObservationSpec | None = None,
                 table: ActionTable | None = None) -> None:
        self.config = config or PolicyConfig()
        self.path = Path(path)
        self.spec = spec or ObservationSpec(window_m=self.config.window_m)
        self.table = table or action_table(self.config.layout)
        self._session = self._open()
        self.providers = tuple(self._session.get_providers())
        try:
            self.metadata = parse_metadata(dict(self._session.get_modelmeta().custom_metadata_map))
            check_metadata(self.metadata, self.spec, self.table)
        except ModelRefused as exc:
            raise ModelRefused(f"{self.path}: {exc}") from None
        self.hidden_size = int(self.metadata["hidden_size"])
        self._check_graph()
        size = self.spec.size
        self._frame = np.zeros((1, 1, size, size), np.uint8)
        self.h = np.zeros((1, self.hidden_size), np.float32)
        self._feed = {"frame": self._frame, "h_in": self.h}
        self._trial_run()

    # ------------------------------------------------------------------ use
    def run(self, frame: np.ndarray, h: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        self._frame[0, 0] = frame
        self._feed["h_in"] = self.h if h is None else np.ascontiguousarray(h, np.float32).reshape(1, -1)
        q, h_out = self._session.run(OUTPUTS, self._feed)
        self.h = h_out
        return q.reshape(-1), h_out

    def reset(self) -> None:
        self.h = np.zeros((1, self.hidden_size), np.float32)

    # ------------------------------------------------------------------ checks
    def _open(self):
        import onnxruntime as ort
        if not self.path.is_file():
            raise ModelRefused(f"{self.path}: no such model file")
        options = ort.SessionOptions()
        options.intra_op_num_threads = self.config.intra_op_threads
        options.inter_op_num_threads = 1
        options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        options.log_severity_level = 3                      # no warnings on stderr: refusals are our one line
        providers = choose_providers(tuple(self.config.providers), ort.get_available_providers())
        try:
            return ort.InferenceSession(str(self.path), sess_options=options, providers=providers)
        except Exception as exc:  # onnxruntime raises its own types for bad protobufs, bad graphs, bad ops
            raise ModelRefused(f"{self.path}: not a usable ONNX model ({one_line(exc, 120)})") from None

    def _check_graph(self) -> None:
        size, hidden = self.spec.size, self.hidden_size
        want_in = {"frame": ("tensor(uint8)", (1, 1, size, size)), "h_in": ("tensor(float)", (1, hidden))}
        want_out = {"q": ("tensor(float)", (1, N_ACTIONS)), "h_out": ("tensor(float)", (1, hidden))}
        for kind, args, names, want in (("inputs", self._session.get_inputs(), INPUTS, want_in),
                                        ("outputs", self._session.get_outputs(), OUTPUTS, want_out)):
            got = [a.name for a in args]
            if sorted(got) != sorted(names):
                raise ModelRefused(f"{self.path}: graph {kind} {got}, expected {list(names)}")
            for a in args:
                dtype, shape = want[a.name]
                if a.type != dtype:
                    raise ModelRefused(f"{self.path}: {a.name} is {a.type}, expected {dtype}")
                if not _shape_fits(a.shape, shape):
                    raise ModelRefused(f"{self.path}: {a.name} has shape {list(a.shape)}, expected {list(shape)}")

    def _trial_run(self) -> None:
        try:
            q, h = self.run(np.zeros((self.spec.size, self.spec.size), np.uint8))
        except Exception as exc:  # a graph that loads but cannot run on our input
            raise ModelRefused(f"{self.path}: trial run failed ({one_line(exc, 120)})") from None
        finally:
            self.reset()
        if q.shape != (N_ACTIONS,) or h.shape != (1, self.hidden_size):
            raise ModelRefused(f"{self.path}: trial run gave q {q.shape} / h_out {h.shape}, expected "
                               f"({N_ACTIONS},) / (1, {self.hidden_size})")
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(h))):
            raise ModelRefused(f"{self.path}: trial run gave non-finite values")


def _shape_fits(got, want: tuple[int, ...]) -> bool:
    """A graph dimension matches when equal, or symbolic / unknown (a named batch axis): the trial run then
    checks the real shape."""
    if len(got) != len(want):
        return False
    return all(not isinstance(g, int) or g == w for g, w in zip(got, want))
