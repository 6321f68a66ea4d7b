"""Local control: DWA window and sampling (dwa.py), acceleration-aware rollouts (ramp.py), exact footprint check
and the padding ladder (footprint.py), critics (critics/), the controller that ties them together
(controller.py), and the recovery motions the goal life cycle runs when DWA is boxed in or stalled
(recovery.py)."""
from .config import ControllerConfig
from .controller import DwaController, DwaDebug, NoLegalTrajectory, goal_reached
from .dwa import VelocityWindow, velocity_window
from .footprint import warm_up as _warm_up_footprint


def warm_up() -> None:
    """Compile (or load from numba's on-disk cache) every control kernel: footprint, ramped rollouts, path
    alignment, recovery; call once at start-up so no control cycle pays for a JIT compile."""
    import numpy as np

    from ..mapping.layers import snapshot_from_tri
    from ..mapping.snapshot import FREE, OCCUPIED, GridGeometry
    from ..messages import Path, Pose2D
    from .recovery import Recovery

    _warm_up_footprint()
    tri = np.full((40, 40), FREE, np.uint8)
    tri[0, :] = OCCUPIED
    snapshot = snapshot_from_tri(tri, GridGeometry(0.05, 0.0, 0.0, 40, 40), (1.0, 1.0), 0.0)
    pose = Pose2D(0.0, 1.0, 1.0, 0.0)
    DwaController().step(snapshot, pose, (0.2, 0.1), Path(0.0, np.array([(1.0, 1.0), (1.8, 1.2)])), 0.0)
    Recovery().choose(snapshot, pose, 0.0, 0.3)

__all__ = ["ControllerConfig", "DwaController", "DwaDebug", "NoLegalTrajectory", "goal_reached", "VelocityWindow",
           "velocity_window", "warm_up"]
