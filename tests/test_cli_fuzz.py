"""Property test of the CLI: random numeric flags (NaN, inf, huge, negative, not numbers) and random files (random
bytes and near-miss text as config, map, pcap and CAN log) fed to a bounded set of fast commands. Whatever comes in:
an int exit code, at most one line on stderr, no traceback, no internal error, no child process left behind and no
temporary folder left behind. In this interpreter (``runtime.cli.main``) for speed, plus a few real subprocesses."""
from __future__ import annotations

import contextlib
import io
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from runtime.cli import main
from tests.conftest import FIXTURES, REPO

OPENDLV = FIXTURES / "vlp16" / "opendlv_vlp16_sampleshort_strongest.pcap"
DEMO = REPO / "drivers" / "sim" / "maps" / "dm_train_img_1605_c10.yaml"
# the same examples on every run (CI); HEXPLORE_FUZZ_EXAMPLES=N explores N fresh random ones per test instead
FUZZ = settings(max_examples=int(os.environ.get("HEXPLORE_FUZZ_EXAMPLES", 150)), deadline=None,
                derandomize="HEXPLORE_FUZZ_EXAMPLES" not in os.environ, database=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])


def _children() -> set[int]:
    out: set[int] = set()
    for task in os.listdir("/proc/self/task"):
        try:
            with open(f"/proc/self/task/{task}/children") as fh:
                out.update(int(x) for x in fh.read().split())
        except OSError:
            pass
    return out


def _ours(tmp: Path) -> set[str]:
    return {p.name for p in tmp.iterdir() if p.name.startswith(("hexplore-", "tmp"))}


@pytest.fixture
def private_tmp(tmp_path, monkeypatch):
    """tempfile's folder for this test only (other runs on the machine make their own hexplore-* folders)."""
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(tmp))
    monkeypatch.setenv("TMPDIR", str(tmp))
    return tmp


def run_here(argv: list) -> tuple[object, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main([str(a) for a in argv])
        except SystemExit as exc:                  # argparse usage errors and --help
            code = exc.code
    return code, out.getvalue(), err.getvalue()


def check(argv, code, out: str, err: str, children_before: set[int], tmp: Path, tmp_before: set[str]) -> None:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    where = (argv, code, err[-600:])
    assert isinstance(code, int) and 0 <= code <= 255, where
    assert len(lines) <= 1, where
    if code != 0:
        assert len(lines) == 1 and lines[0].startswith("hexplore"), where
    assert "Traceback" not in err + out and "internal error" not in err, where
    assert _children() <= children_before, where
    assert _ours(tmp) <= tmp_before, where


# --------------------------------------------------------------------------------------------- random values
NUMBERS = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.floats(allow_nan=True, allow_infinity=True).map(str),
    st.integers(-2 ** 70, 2 ** 70).map(str),
    st.sampled_from(["nan", "inf", "-inf", "NaN", "Infinity", "1e999", "-1e999", "-0", "0", "0x10", "1_000", "",
                     " ", "٣", "1e-320", "65536", "70000", "-1", "4294967296", "0.5", "True"]),
    st.text(max_size=12),
)

MISSING = "/nonexistent/hexplore-fuzz"
# (prefix, flags): the prefix fails fast once parsing passed (a missing file, a bad precondition), so any value
# that parses ends the command at once
FLAG_CASES = [
    (["sim", "--map", f"{MISSING}.yaml"], ["--speed", "--seed", "--target", "--max-distance", "--max-sim-s",
                                          "--slip"]),
    (["sim", "devices", "--map", f"{MISSING}.yaml"], ["--lidar-port", "--link-port", "--can-port", "--speed",
                                                     "--seed", "--slip", "--tick-s", "--trajectory-hz",
                                                     "--max-sim-s"]),
    (["bench", "explore", "--maps", MISSING, "--explorer", "frontier", "--out", MISSING],
     ["--jobs", "--speed", "--seed", "--target", "--max-sim-s", "--slip"]),
    (["bench", "lidar", MISSING + ".pcap"], ["--repeats", "--batch"]),
    (["bench", "can", "--frames", "5"], ["--warmup", "--port"]),
    (["bench", "sim", "--map", f"{MISSING}.yaml"], ["--seed", "--max-sim-s"]),
    (["bench", "env", "--map", f"{MISSING}.yaml"], ["--steps", "--seed"]),
    (["can", "odometry", MISSING + ".log"], ["--track-width"]),
    (["can", "calibrate", MISSING + ".log"], ["--turns", "--yaw-deg"]),
    (["can", "replay", MISSING + ".log", "--interface", "virtual"], ["--port"]),
    (["lidar", "replay", MISSING + ".pcap"], ["--port", "--position-port", "--speed"]),
    (["maps", "import", "--out", MISSING], ["--resolution", "--scale", "--limit", "--seed"]),
    (["train", "--profile", "nope"], ["--steps", "--seed", "--eval-every", "--eval-maps", "--n-step",
                                      "--demo-steps", "--pretrain-updates"]),
]
FLAG_PICKS = [(prefix, flag) for prefix, flags in FLAG_CASES for flag in flags]


@FUZZ
@given(pick=st.sampled_from(FLAG_PICKS), value=NUMBERS, joined=st.booleans())
def test_random_numeric_flags(private_tmp, pick, value, joined):
    prefix, flag = pick
    argv = [*prefix, f"{flag}={value}"] if joined else [*prefix, flag, value]
    kids, tmp_before = _children(), _ours(private_tmp)
    code, out, err = run_here(argv)
    check(argv, code, out, err, kids, private_tmp, tmp_before)
    assert code != 0, argv                       # every prefix fails once the value passed


# ---------------------------------------------------------------------------------------------- random files
def _near_candump(lines):
    return ("\n".join(lines) + "\n").encode("utf-8", "surrogatepass")


CANDUMP_LINES = st.lists(st.one_of(
    st.sampled_from(["(1765600000.020000) can0 211#0000010000000001", "(1.0) can0 311#0000000100000001 R",
                     "  can0  221   [8]  01 F4 00 00 00 00 00 00", "  can0  311   [4]  00 00", "(x) can0 1#",
                     "(1.0) can0 FFFFFFFFF#00", "(1e400) can0 311#00000001000000010", "  can0  7FF   [64]  00",
                     "(1.0) can0 211##1" + "00" * 70, "(1.0) can0 211#R9"]),
    st.text(max_size=40)), max_size=12).map(lambda ls: _near_candump([ln.replace("\x00", "") for ln in ls]))

TOML_LIKE = st.one_of(
    st.sampled_from([b"[lidar]\nmin_range_m = nan\n", b"[lidar]\nmodel = 3\n", b"[lidar\n", b"x = 1\n",
                     b"[lidar]\nmin_range_m = 1e400\n", b"[sim]\n[sim.range]\nmax_range_m = -1\n",
                     b"[mapping]\nresolution_m = inf\n", "[lidar]\nmodel = 'é'\n".encode("latin-1")]),
    st.text(max_size=200).map(lambda t: t.encode("utf-8", "surrogatepass")),
)

YAML_LIKE = st.one_of(
    st.sampled_from([b"image: m.png\nresolution: .nan\nstart: [1, 1, 0]\n", b"image: [1]\n", b"- 1\n- 2\n",
                     b"image: m.png\nresolution: 0.05\norigin: [a, b]\n", b"resolution: 0.05\n", b"{{{",
                     b"image: m.png\nresolution: 1e999\n", b"a: &a [*a]\n", b"image: ../../../../etc/passwd\n"
                     b"resolution: 0.05\nstart: [0, 0, 0]\n", b"image: m.png\nresolution: 0.05\nnegate: x\n"]),
    st.text(max_size=200).map(lambda t: t.encode("utf-8", "surrogatepass")),
)

PCAP_LIKE = st.one_of(
    st.binary(max_size=3000).map(lambda b: OPENDLV.read_bytes()[:24] + b),          # a pcap header, then junk
    st.integers(24, 6000).map(lambda n: OPENDLV.read_bytes()[:n]),                  # cut anywhere
    st.tuples(st.integers(0, 40_000), st.binary(min_size=1, max_size=8)).map(        # one corruption
        lambda t: _patched(t[0], t[1])),
)


def _patched(at: int, data: bytes) -> bytes:
    raw = bytearray(OPENDLV.read_bytes()[:60_000])
    raw[at:at + len(data)] = data
    return bytes(raw)


FILES = st.one_of(st.binary(max_size=4000), CANDUMP_LINES, TOML_LIKE, YAML_LIKE, PCAP_LIKE)
COMMANDS = [
    ("lidar", "info", "{f}"), ("lidar", "info", "{f}", "--json"), ("lidar", "decode", "{f}", "--out", "{out}"),
    ("lidar", "info", str(OPENDLV), "--config", "{f}"),
    ("can", "decode", "{f}"), ("can", "odometry", "{f}"), ("can", "calibrate", "{f}", "--turns", "1"),
    ("sim", "--map", "{f}", "--max-sim-s", "0.5"), ("sim", "devices", "--map", "{f}", "--max-sim-s", "0.1"),
    ("sim", "--map", str(DEMO), "--config", "{f}", "--max-sim-s", "0.5"),
    ("bench", "explore", "--maps", "{f}", "--explorer", "frontier", "--out", "{out}", "--max-sim-s", "0.5"),
]
SUFFIX = {"lidar": ".pcap", "can": ".log", "sim": ".yaml", "bench": ".yaml"}


@FUZZ
@given(command=st.sampled_from(COMMANDS), data=FILES)
def test_random_files(private_tmp, tmp_path_factory, command, data):
    folder = tmp_path_factory.mktemp("fuzz")
    suffix = ".toml" if "--config" in command else SUFFIX[command[0]]
    path = folder / f"input{suffix}"
    path.write_bytes(data)
    argv = [a.replace("{f}", str(path)).replace("{out}", str(folder / "out")) for a in command]
    kids, tmp_before = _children(), _ours(private_tmp)
    code, out, err = run_here(argv)
    check(argv, code, out, err, kids, private_tmp, tmp_before)


# ---------------------------------------------------------------------------------------- the real entry point
@pytest.mark.parametrize("argv, data", [
    (["can", "decode", "{f}.log"], bytes(range(256)) * 3 + b"\n(1.0) can0 211#00\n"),
    (["lidar", "info", "{f}.pcap"], OPENDLV.read_bytes()[:24] + os.urandom(2000)),
    (["sim", "--map", "{f}.yaml", "--speed", "nan"], b"image: m.png\n"),
    (["sim", "--map", "{f}.yaml"], b"image: m.png\nresolution: 0.05\nstart: [1, 1, 0]\n"),
    (["sim", "--mode", "realtime", "--map", str(DEMO), "--config", "{f}.toml"], os.urandom(300)),
])
def test_random_input_through_the_real_entry_point(tmp_path, argv, data):
    base = tmp_path / "input"
    argv = [a.replace("{f}", str(base)) for a in argv]
    Path(next(a for a in argv if a.startswith(str(base)))).write_bytes(data)
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    env = {k: v for k, v in os.environ.items() if k != "HEXPLORE_DEBUG"}
    env["TMPDIR"] = str(tmp)
    proc = subprocess.run([sys.executable, "-m", "runtime.cli", *argv], capture_output=True, text=True, cwd=REPO,
                          env=env, timeout=120)
    check(argv, proc.returncode, proc.stdout, proc.stderr, set(), tmp, set())
    assert proc.returncode != 0 and list(tmp.iterdir()) == []
