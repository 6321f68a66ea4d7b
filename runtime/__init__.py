"""hexplore runtime: what runs on the robot. Never imports torch or the simulator."""

__version__ = "0.1.0"
