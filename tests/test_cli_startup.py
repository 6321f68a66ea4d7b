"""Start-up and deployment: ``hexplore --help`` imports nothing heavy (commands declare their parsers with light
imports; lazy commands load on use), numba's cache goes to a writable state directory when the install is
read-only, and a realtime run that cannot keep up, or a SIGTERM, ends as it should."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from types import SimpleNamespace

import pytest

from runtime import cli
from tests.conftest import FIXTURES, REPO

HEAVY = ("numpy", "numba", "can", "cantools", "onnxruntime", "torch", "cv2", "scipy", "yaml", "llvmlite")
DEMO = REPO / "drivers" / "sim" / "maps" / "dm_train_img_1605_c10.yaml"
OPENDLV = FIXTURES / "vlp16" / "opendlv_vlp16_sampleshort_strongest.pcap"


def _python(code: str, env: dict | None = None, timeout: float = 120) -> subprocess.CompletedProcess:
    full = {k: v for k, v in os.environ.items() if k not in ("HEXPLORE_DEBUG", "NUMBA_CACHE_DIR")}
    full.update(env or {})
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, env=full,
                          timeout=timeout)


# ------------------------------------------------------------------------------------------ 9. --help is light
def test_building_the_parser_imports_nothing_heavy():
    proc = _python("import json, sys, time\n"
                   "t = time.perf_counter()\n"
                   "import runtime.cli\n"
                   "runtime.cli.build_parser()\n"
                   "dt = time.perf_counter() - t\n"
                   f"print(json.dumps({{'s': dt, 'heavy': [m for m in {HEAVY!r} if m in sys.modules]}}))")
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    print(f"build_parser: {out['s'] * 1000:.0f} ms")
    assert out["heavy"] == [], out


def test_help_answers_and_lists_every_command():
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "runtime.cli", "--help"], capture_output=True, text=True,
                          cwd=REPO, timeout=60)
    print(f"hexplore --help: {(time.perf_counter() - t0) * 1000:.0f} ms (interpreter start included)")
    assert proc.returncode == 0, proc.stderr
    for name in ("lidar", "can", "bench", "sim", "maps", "demo", "train", "export"):
        assert f"    {name}" in proc.stdout, name
    bench = subprocess.run([sys.executable, "-m", "runtime.cli", "bench", "--help"], capture_output=True, text=True,
                           cwd=REPO, timeout=60)
    for name in ("lidar", "can", "explore", "latency", "sim", "env"):
        assert f"    {name}" in bench.stdout, name


@pytest.mark.parametrize("argv, flag", [
    (["bench", "latency", "--help"], "--reps"),
    (["maps", "import", "--help"], "--houseexpo"),
    (["sim", "devices", "--help"], "--lidar-port"),
    (["bench", "sim", "--help"], "--max-sim-s"),
])
def test_lazy_commands_show_their_own_help(capsys, argv, flag):
    with pytest.raises(SystemExit) as exc:
        cli.main(argv)
    assert exc.value.code == 0 and flag in capsys.readouterr().out


def test_lazy_commands_dispatch_to_their_handlers():
    parser = cli.build_parser()
    from drivers.sim import devices, maps_import
    from runtime.bench import latency as bench_latency, sim_speed as bench_sim
    cases = [(["bench", "latency", "--reps", "3"], bench_latency._command),
             (["bench", "sim", "--max-sim-s", "2"], bench_sim._command),
             (["maps", "import", "--out", "x", "--dungeon", "a.png"], maps_import._command),
             (["sim", "devices", "--map", "m.yaml"], devices.run_devices)]
    for argv, handler in cases:
        assert cli.build_parser().parse_args(argv).handler is handler, argv
    assert parser.parse_args(["sim", "--map", "m.yaml"]).sim_command is None


# -------------------------------------------------------------------------------- 10. numba's cache directory
def test_numba_cache_dir_rules(tmp_path):
    pkg = tmp_path / "pkg"
    (pkg / "sub" / "__pycache__").mkdir(parents=True)
    read_only = {pkg / "sub" / "__pycache__"}
    never = lambda p: p not in read_only                      # noqa: E731 - only that __pycache__ is read-only
    always = lambda p: True                                   # noqa: E731
    env = {"HOME": str(tmp_path / "home")}
    assert cli.numba_cache_dir(env, [pkg], always) is None                      # writable install: numba's own
    assert cli.numba_cache_dir({**env, "NUMBA_CACHE_DIR": "/x"}, [pkg], never) is None     # the user's choice
    assert cli.numba_cache_dir(env, [pkg], never) == str(tmp_path / "home" / ".cache" / "hexplore" / "numba")
    assert cli.numba_cache_dir({**env, "XDG_CACHE_HOME": "/xdg"}, [pkg], never) == "/xdg/hexplore/numba"
    assert cli.numba_cache_dir({**env, "XDG_CACHE_HOME": "/xdg", "STATE_DIRECTORY": "/var/lib/hexplore:/other"},
                               [pkg], never) == "/var/lib/hexplore/numba"
    assert cli.numba_cache_dir(env, [pkg], lambda p: p != pkg) is not None      # the package folder itself


def test_a_read_only_install_caches_numba_in_the_state_directory(tmp_path):
    """In a fresh interpreter whose package folders read as not writable: NUMBA_CACHE_DIR is set before numba
    loads, and the decode kernels' cache files land under $XDG_CACHE_HOME/hexplore/numba."""
    code = ("import os, sys, runtime.cli as c\n"
            "c._writable = lambda p: False\n"
            f"rc = c.main(['lidar', 'decode', {str(OPENDLV)!r}, '--out', {str(tmp_path / 'o.npz')!r}])\n"
            "import numba\n"
            "print(rc, os.environ.get('NUMBA_CACHE_DIR'), numba.config.CACHE_DIR)\n")
    proc = _python(code, env={"XDG_CACHE_HOME": str(tmp_path / "xdg")}, timeout=300)
    assert proc.returncode == 0, proc.stderr[-800:]
    rc, env_dir, numba_dir = proc.stdout.splitlines()[-1].split()
    want = str(tmp_path / "xdg" / "hexplore" / "numba")
    assert rc == "0" and env_dir == want and numba_dir == want
    cached = list(Path(want).rglob("*.nbi"))
    assert cached, list(Path(want).rglob("*"))
    assert any("kernel" in p.name for p in cached)
    # under systemd, STATE_DIRECTORY wins
    proc = _python("import os, runtime.cli as c\nc._writable = lambda p: False\nc._prepare_environment()\n"
                   "print(os.environ['NUMBA_CACHE_DIR'])",
                   env={"STATE_DIRECTORY": str(tmp_path / "state"), "XDG_CACHE_HOME": str(tmp_path / "xdg")})
    assert proc.stdout.strip() == str(tmp_path / "state" / "numba")


def test_a_writable_checkout_leaves_numba_alone():
    proc = _python("import os, runtime.cli as c\nc._prepare_environment()\n"
                   "print(os.environ.get('NUMBA_CACHE_DIR'))")
    writable = os.access(REPO / "runtime", os.W_OK)
    assert proc.stdout.strip() == ("None" if writable else proc.stdout.strip())


# ---------------------------------------------------------------------------- 12. keeping up, and SIGTERM
def _result(control_hz, commands=None, sim_s=12.0):
    settings = SimpleNamespace(controller=SimpleNamespace(control_period_s=0.05),
                               base=SimpleNamespace(command_rate_hz=50.0))
    realtime = {"control_hz": control_hz, "sim_s": sim_s}
    if commands is not None:
        realtime["command_interval_sim_ms"] = {"n": commands}
    return SimpleNamespace(realtime=realtime, settings=settings)


def test_a_realtime_run_that_fell_behind_says_so():
    from drivers.sim.harness.commands import kept_up
    assert kept_up(_result(19.7), 4.0) is None
    assert kept_up(_result(None), 4.0) is None
    line = kept_up(_result(2.5), 50.0)
    assert "could not keep up at --speed 50" in line and "2.5 Hz of 20 Hz" in line
    # with no goal yet control cycles cost nothing and can pass at any speed (measured at --speed 200: 11-12 Hz of
    # 20); the 0x111 stream still says the run fell behind (21 commands per sim second of 50)
    assert kept_up(_result(19.7, commands=600), 4.0) is None
    line = kept_up(_result(11.9, commands=254, sim_s=12.1), 200.0)
    assert "21 commands per sim second to the base of 50" in line


def _children(pid: int) -> set[int]:
    out: set[int] = set()
    try:
        for task in os.listdir(f"/proc/{pid}/task"):
            with open(f"/proc/{pid}/task/{task}/children") as fh:
                out.update(int(x) for x in fh.read().split())
    except OSError:
        pass
    return out


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().split(")")[-1].split()[0] != "Z"
    except OSError:
        return False


def _work_dir(pid: int) -> Path | None:
    """The realtime run's temporary folder, from its devices process's ``--truth-out`` argument."""
    try:
        argv = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
    except OSError:
        return None
    for flag, value in zip(argv, argv[1:]):
        if flag == b"--truth-out":
            return Path(value.decode()).parent
    return None


def test_sigterm_ends_a_realtime_sim_like_ctrl_c(tmp_path):
    """SIGTERM a few seconds into a realtime run: it ends within seconds, exit 143 with one line, after the same
    clean-up as Ctrl-C (its devices process is gone, its temporary folder removed). About 10 s."""
    proc = subprocess.Popen([sys.executable, "-m", "runtime.cli", "sim", "--mode", "realtime", "--map", str(DEMO),
                             "--explorer", "frontier", "--sensor", "scan2d", "--out", str(tmp_path / "out")],
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        children: set[int] = set()
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not children:     # until the devices process runs
            time.sleep(0.2)
            children = _children(proc.pid)
            assert proc.poll() is None, proc.communicate()
        assert children, "no devices process started"
        work = {_work_dir(c) for c in children} - {None}
        time.sleep(3.0)                                          # into the run
        t0 = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=20)
        took = time.monotonic() - t0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    print(f"SIGTERM -> exit in {took:.2f} s, rc {proc.returncode}")
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert proc.returncode == 143 and lines[-1] == "hexplore: error: terminated (SIGTERM)", (proc.returncode, err)
    assert "Traceback" not in err and took < 10.0
    assert not any(_alive(c) for c in children)
    assert work and all(str(d).startswith(tempfile.gettempdir()) and not d.exists() for d in work), work


def test_a_realtime_run_far_beyond_the_machine_exits_1():
    """At 200x real time no machine runs 4000 control cycles a second: the run says so instead of a normal line."""
    proc = subprocess.run([sys.executable, "-m", "runtime.cli", "sim", "--mode", "realtime", "--speed", "200",
                           "--map", str(DEMO), "--explorer", "frontier", "--sensor", "scan2d", "--max-sim-s", "30"],
                          capture_output=True, text=True, cwd=REPO, timeout=180)
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert proc.returncode == 1 and len(lines) == 1, (proc.returncode, proc.stderr[-800:])
    assert "could not keep up at --speed 200" in lines[0] and proc.stdout == ""


def test_a_lazy_command_that_cannot_load_is_one_line(monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "runtime.bench.latency", None)      # its import fails
    monkeypatch.delenv("HEXPLORE_DEBUG", raising=False)
    with pytest.raises(SystemExit) as exc:
        cli.main(["bench", "latency", "--reps", "1"])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and len(err.strip().splitlines()) == 1
    assert "cannot load 'hexplore bench latency'" in err and "Traceback" not in err

