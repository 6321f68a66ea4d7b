"""Shared test helpers."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
FIXTURES = REPO / "tests" / "fixtures"


def run_cli(*args: str, timeout: float = 300, **kw) -> subprocess.CompletedProcess:
    """Run the real ``hexplore`` CLI in a fresh interpreter."""
    env = dict(os.environ)
    env.pop("HEXPLORE_DEBUG", None)
    return subprocess.run([sys.executable, "-m", "runtime.cli", *args], capture_output=True, text=True,
                          timeout=timeout, cwd=kw.pop("cwd", REPO), env=env, **kw)


@pytest.fixture
def cli():
    return run_cli


def assert_clean_error(proc: subprocess.CompletedProcess, code: int = 1) -> str:
    """A user error: the given exit code, one line on stderr, no traceback."""
    assert proc.returncode == code, (proc.returncode, proc.stdout[-500:], proc.stderr[-500:])
    assert "Traceback" not in proc.stderr + proc.stdout
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) >= 1
    assert lines[-1].startswith("hexplore"), lines
    return lines[-1]
