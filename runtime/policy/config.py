"""Settings of the learned goal chooser (TOML table ``[explore.policy]``): the observation, the action layout,
the ONNX session and the validity rules. The observation and the layout must match the model's metadata (a model
trained on another window or table is refused, not silently misread)."""
from __future__ import annotations

from dataclasses import dataclass

from ..config import positive

DEFAULT_PROVIDERS = ("TensorrtExecutionProvider", "CUDAExecutionProvider", "CPUExecutionProvider")


@dataclass(frozen=True)
class PolicyConfig:
    model_path: str = ""               # ONNX model; "" = the shipped one (runtime/models/)
    window_m: float = 12.6             # observation window side (metres); must equal the model's
    layout: str = "rings"              # action layout (runtime/policy/actions.py); must equal the model's
    providers: tuple[str, ...] = DEFAULT_PROVIDERS   # tried in order, those present only; CPU always last
    intra_op_threads: int = 1          # onnxruntime intra-op threads (one: the other core runs the loops)
    min_goal_distance_m: float = 0.5   # actions nearer than this to the robot are no move
    min_info_gain_m2: float = 1.0      # unknown area a goal must see to be worth going to (information gain)
    info_range_m: float = 4.0          # the sensor's effective range: what a goal can see
    info_min_range_m: float = 0.3      # ... and its minimum range
    info_rays: int = 24                # rays cast per goal for the information gain
    repeat_radius_m: float = 0.5       # (hybrid) a goal this near a failed one repeats it: rescue instead

    def __post_init__(self) -> None:
        for name in ("window_m", "info_range_m", "repeat_radius_m"):
            positive(name, getattr(self, name))
        if self.min_goal_distance_m < 0 or self.min_info_gain_m2 < 0 or self.info_min_range_m < 0:
            raise ValueError("min_goal_distance_m, min_info_gain_m2 and info_min_range_m must be >= 0")
        if self.info_rays < 4 or self.intra_op_threads < 1:
            raise ValueError("info_rays must be >= 4 and intra_op_threads >= 1")
        if "CPUExecutionProvider" in self.providers and self.providers[-1] != "CPUExecutionProvider":
            raise ValueError("providers: CPUExecutionProvider must come last")
