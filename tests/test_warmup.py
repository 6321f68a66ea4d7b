"""The start-up warm-up's parts: the child that compiles a cold cache, the compiler's pages handed back, and the
guard that reports a kernel compiled after the warm-up."""
from __future__ import annotations

import subprocess
import sys
import textwrap

import numba
import pytest

from runtime.clock import SimClock
from runtime.settings import Settings
from runtime.warmup import LateCompiles, warm_up_in_child
from tests.conftest import REPO


def test_a_compile_after_the_warm_up_is_an_event_naming_the_kernel():
    clock = SimClock(12.5)
    guard = LateCompiles(clock)
    try:
        @numba.njit(cache=False)
        def not_warmed(x):
            return x + 1

        assert not_warmed(1) == 2
        assert not_warmed(2) == 3                  # the second call runs compiled code: no second event
        events = guard.take_events()
    finally:
        guard.close()
    assert [(e.kind, e.stamp_s) for e in events] == [("late_compile", 12.5)]
    assert events[0].detail.endswith("not_warmed")
    assert guard.take_events() == []
    not_warmed(2.5)                                # a new signature compiles, but the guard is closed
    assert guard.take_events() == []


def test_the_warm_up_child_reports_why_it_failed_in_one_line():
    assert warm_up_in_child("frontier", Settings()) is None
    reason = warm_up_in_child("no-such-explorer", Settings())
    assert reason is not None and reason.startswith("warm-up child exited 1: ") and "\n" not in reason
    assert "no-such-explorer" in reason


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="madvise(MADV_PAGEOUT) and /proc are Linux's")
def test_llvm_text_pages_leave_the_resident_set_after_the_warm_up():
    script = textwrap.dedent("""
        import numba
        from runtime.warmup import release_compiler_pages
        def rss_file_kb():
            return next(int(l.split()[1]) for l in open('/proc/self/status') if l.startswith('RssFile'))
        @numba.njit
        def f(x):
            return x * 2
        f(1)                                       # LLVM compiled: its code is resident
        before = rss_file_kb()
        released = release_compiler_pages()
        after = rss_file_kb()
        assert f(3) == 6                           # compiled code still runs
        @numba.njit
        def g(x):
            return x - 1
        assert g(3) == 2                           # and LLVM still compiles (its pages fault back in)
        print(released, before, after)
    """)
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, cwd=REPO, timeout=120)
    assert done.returncode == 0, done.stderr
    released_mb, before_kb, after_kb = map(float, done.stdout.split())
    assert released_mb > 20                        # libllvmlite's text mapping
    assert after_kb < before_kb - 5 * 1024
