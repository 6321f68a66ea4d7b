"""Simulator and benchmark commands, plugged into the CLI through the ``hexplore.commands`` entry point so that
``runtime/`` never imports ``drivers.sim``."""
from __future__ import annotations


def register(commands) -> None:
    """Add ``hexplore sim ...`` and the simulator-backed ``hexplore bench ...`` commands."""
