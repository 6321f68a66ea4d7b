"""Start-up warm-up: compile (or load from numba's cache) every kernel and touch every lazy import before the
first real input, so no decision, plan, decode or control cycle pays for a JIT compile on the robot.

``warm_up_in_child`` runs the same warm-up in a child process first (``python -m runtime.warmup``). On a cold cache
the child compiles and saves every kernel, and the robot's process only loads them: LLVM keeps the memory it used
to compile (~300 MB for the whole runtime) and never gives it back, so compiling in the long-lived process would
cost its RSS budget for the whole run."""
from __future__ import annotations

import pickle
import subprocess
import sys
import time

import numba.core.event as numba_events
import numpy as np

from drivers.vlp16.pipeline import warm_up as warm_up_lidar

from .control import warm_up as warm_up_control
from .control.controller import DwaController
from .explore.base import make_explorer
from .mapping.warm import warm_up as warm_up_mapping
from .mapping.layers import snapshot_from_tri
from .mapping.snapshot import FREE, UNKNOWN, GridGeometry
from .messages import Event, Pose2D
from .planning.astar import AStarPlanner
from .planning.astar import warm_up as warm_up_planning
from .policy.validity import warm_up as warm_up_validity


def warm_up(explorer: str, settings) -> float:
    """Run each stage once on a tiny synthetic scene; returns the seconds it took. ``explorer`` is warmed on a
    throwaway instance, so the real one starts with a clean memory."""
    t0 = time.perf_counter()
    warm_up_lidar(settings.lidar)                  # the decoder's kernels (on the ingest thread they would hold the GIL)
    warm_up_mapping()
    warm_up_planning()
    warm_up_control()
    warm_up_validity()                             # the learned explorers' information-gain kernel
    n = 80
    tri = np.full((n, n), UNKNOWN, np.uint8)
    tri[10:70, 10:40] = FREE                       # a known room whose right half is unexplored
    geometry = GridGeometry(settings.mapping.resolution_m, -2.0, -2.0, n, n)
    snapshot = snapshot_from_tri(tri, geometry, (-0.75, 0.0), 0.0, settings.robot, settings.mapping)
    throwaway = make_explorer(explorer, settings.explore, 0)    # dqn / hybrid: its ONNX session is loaded and run
    throwaway.step(snapshot, 0.0, 0.0)                            # (the real explorer's session runs once on load)
    try:
        path = AStarPlanner(settings.planner).plan(snapshot, (-0.75, 0.0), (-0.6, 0.3))
    except Exception:          # a warm-up scene the planner dislikes must not stop the robot from starting
        path = None
    DwaController(settings.robot, settings.controller).step(snapshot, Pose2D(0.0, -0.75, 0.0, 0.0), (0.0, 0.0),
                                                            path, 0.0)
    return time.perf_counter() - t0


def warm_up_in_child(explorer: str, settings, timeout_s: float = 1800.0) -> str | None:
    """``warm_up(explorer, settings)`` in a child process (see the module's docstring); None when it succeeded, else
    a one-line reason. A failed child is not fatal: the caller's own warm-up then compiles what is missing."""
    try:
        done = subprocess.run([sys.executable, "-m", "runtime.warmup"], input=pickle.dumps((explorer, settings)),
                              capture_output=True, timeout=timeout_s)
    except (OSError, subprocess.TimeoutExpired) as e:
        return f"warm-up child did not finish: {e}"
    if done.returncode != 0:
        lines = done.stderr.decode(errors="replace").strip().splitlines()
        return f"warm-up child exited {done.returncode}: {lines[-1] if lines else 'no message'}"
    return None


MADV_DONTNEED = 4


def release_compiler_pages(libraries: tuple[str, ...] = ("libllvmlite",)) -> float:
    """Unmap LLVM's code pages from this process (MB released; 0 where madvise or /proc is missing).

    LLVM's static constructors touch most of its ~80 MB of text at import (how much stays mapped depends on the
    kernel's page-cache folio sizes: 60-110 MB measured here), and only compiling or loading a kernel runs it again;
    after the warm-up the loops never do (``LateCompiles`` reports it if they do). The pages stay in the page cache
    and fault back in on use, so this changes nothing but the RSS they were counted in. Only clean executable
    mappings are touched: MADV_DONTNEED on a private mapping would discard a dirty (relocated) page."""
    import ctypes
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        madvise = libc.madvise
        madvise.argtypes = [ctypes.c_void_p, ctypes.c_size_t, ctypes.c_int]
        spans = _clean_text_mappings(libraries)
    except (OSError, AttributeError):
        return 0.0
    released = 0
    for start, end in spans:
        if madvise(start, end - start, MADV_DONTNEED) == 0:
            released += end - start
    return released / 2**20


def _clean_text_mappings(libraries: tuple[str, ...]) -> list[tuple[int, int]]:
    """(start, end) of each r-xp mapping of the named libraries with no private dirty page, from /proc/self/smaps."""
    out, current = [], None
    with open("/proc/self/smaps") as smaps:
        for line in smaps:
            fields = line.split()
            if "-" in fields[0] and len(fields) >= 5:          # a mapping's header line
                current = None
                if len(fields) >= 6 and fields[1] == "r-xp" and any(name in fields[5] for name in libraries):
                    current = tuple(int(x, 16) for x in fields[0].split("-"))
            elif current is not None and fields[0] == "Private_Dirty:":
                if int(fields[1]) == 0:
                    out.append(current)
                current = None
    return out


class LateCompiles:
    """A numba compile after the warm-up, as an event: the kernel it names was not warmed, and its compile held the
    GIL on a loop's thread (tens of ms to seconds). ``take_events`` is the LiveRun's event source."""

    def __init__(self, clock) -> None:
        self._clock, self._events = clock, []
        self._listener = _CompileListener(self._note)
        numba_events.register("numba:compile", self._listener)

    def _note(self, name: str) -> None:
        self._events.append(Event(self._clock.now(), "runtime", "late_compile", name))   # list.append: thread-safe

    def take_events(self) -> list[Event]:
        out, self._events = self._events, []
        return out

    def close(self) -> None:
        numba_events.unregister("numba:compile", self._listener)


class _CompileListener(numba_events.Listener):
    def __init__(self, note) -> None:
        self._note = note

    def on_start(self, event) -> None:
        dispatcher = (event.data or {}).get("dispatcher")
        func = getattr(dispatcher, "py_func", None)
        self._note(f"{getattr(func, '__module__', '?')}.{getattr(func, '__qualname__', dispatcher)}")

    def on_end(self, event) -> None:
        pass


if __name__ == "__main__":          # the child of warm_up_in_child: (explorer, settings) pickled on stdin
    warm_up(*pickle.load(sys.stdin.buffer))
