"""`hexplore bench ...` commands (being written)."""
from __future__ import annotations


def register(commands) -> None:
    """Add this group's commands to the CLI (see runtime.cli.Commands)."""
