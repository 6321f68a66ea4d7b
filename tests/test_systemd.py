"""The systemd units (systemd/) and `hexplore install-service` (issue 11): rendered into a temporary prefix with this
checkout's venv and config, then checked by the real `systemd-analyze verify` on each unit alone and on both
together. `verify` exits 0 on what it only warns about (an unknown key, a value it cannot parse: "ignoring"), so
any output at all fails the test; a broken unit shows that the check can fail.

`systemd-analyze verify` needs no running systemd (this container has none as PID 1): it loads the files, resolves
their dependencies from the unit path plus the files' own folder, and checks that each ExecStart binary exists and
is executable. What it cannot check here is the service running under systemd (READY/WATCHDOG against the real
manager): tests/test_sdnotify.py checks those messages on a notify socket of its own.
"""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from tests.conftest import REPO, assert_clean_error, run_cli

# the venv running the tests (make test's .venv in a checkout)
VENV = Path(sys.prefix) if (Path(sys.prefix) / "bin" / "hexplore").exists() else REPO / ".venv"
CONFIG = REPO / "configs" / "robot.toml"
UNITS = Path("etc/systemd/system")
ANALYZE = shutil.which("systemd-analyze")
needs_analyze = pytest.mark.skipif(ANALYZE is None, reason="systemd-analyze is not installed (apt install systemd)")


def install(prefix: Path, *extra: str) -> subprocess.CompletedProcess:
    return run_cli("install-service", "--prefix", str(prefix), "--venv", str(VENV), "--config", str(CONFIG), *extra,
                   timeout=60)


def verify(*units: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "SYSTEMD_LOG_COLOR": "0", "SYSTEMD_PAGER": ""}
    return subprocess.run([ANALYZE, "verify", "--man=no", *map(str, units)], capture_output=True, text=True,
                          timeout=60, env=env)


def settings(text: str) -> list[tuple[str, str, str]]:
    """(section, key, value) of a unit file, in order (keys repeat: ExecStart)."""
    out, section = [], ""
    for line in text.splitlines():
        line = line.strip()
        if not line or line.startswith(("#", ";")):
            continue
        if line.startswith("["):
            section = line.strip("[]")
            continue
        key, _, value = line.partition("=")
        out.append((section, key.strip(), value.strip()))
    return out


def values(text: str, section: str, key: str) -> list[str]:
    return [v for s, k, v in settings(text) if (s, k) == (section, key)]


@pytest.fixture(scope="module")
def rendered(tmp_path_factory) -> Path:
    prefix = tmp_path_factory.mktemp("root")
    done = install(prefix)
    assert done.returncode == 0, done.stderr
    assert "staged under" in done.stdout and "systemctl daemon-reload" in done.stdout
    return prefix


def test_install_service_renders_the_real_paths(rendered):
    service = (rendered / UNITS / "hexplore.service").read_text()
    can_unit = (rendered / UNITS / "hexplore-can.service").read_text()
    assert values(service, "Service", "ExecStart") == [f"{VENV}/bin/hexplore run --config {CONFIG}"]
    assert "/opt/hexplore/venv" not in service and "/etc/hexplore/robot.toml" not in service
    for key, want in {"Type": "notify", "NotifyAccess": "main", "WatchdogSec": "5s", "Restart": "on-failure",
                      "User": "hexplore", "Group": "hexplore", "StateDirectory": "hexplore", "KillSignal": "SIGTERM",
                      "NoNewPrivileges": "yes", "ProtectSystem": "strict", "PrivateTmp": "yes"}.items():
        assert values(service, "Service", key) == [want], key
    assert values(service, "Unit", "Wants") == ["hexplore-can.service network-online.target"]
    assert "hexplore-can.service" in values(service, "Unit", "After")[0]
    assert not [k for s, k, _ in settings(service) if k in ("Requires", "BindsTo", "Requisite")]
    assert "AF_CAN" in values(service, "Service", "RestrictAddressFamilies")[0]
    assert not values(service, "Service", "MemoryDenyWriteExecute")        # numba's JIT writes executable code
    ip = values(can_unit, "Service", "ExecStart")[1].split()[0]
    assert os.access(ip, os.X_OK) and Path(ip).name == "ip"
    assert values(can_unit, "Service", "ExecStart") == [
        f"-{ip} link set can0 down", f"{ip} link set can0 type can bitrate 500000 restart-ms 100",
        f"{ip} link set can0 up"]
    assert values(can_unit, "Service", "Type") == ["oneshot"] and values(can_unit, "Unit", "Before") == [
        "hexplore.service"]
    assert (rendered / "etc/sysctl.d/90-hexplore.conf").read_text().rstrip().endswith("net.core.rmem_max = 8388608")
    assert (rendered / "etc/sysusers.d/hexplore.conf").read_text().rstrip().endswith(
        'u hexplore - "hexplore exploration runtime" /var/lib/hexplore')


@needs_analyze
@pytest.mark.parametrize("name", ["hexplore.service", "hexplore-can.service"])
def test_systemd_analyze_verify_passes_on_each_unit_alone(rendered, tmp_path, name):
    alone = tmp_path / name                       # a folder of its own: verify finds no sibling unit
    shutil.copy(rendered / UNITS / name, alone)
    done = verify(alone)
    assert done.returncode == 0 and not (done.stdout + done.stderr).strip(), done.stdout + done.stderr


@needs_analyze
def test_systemd_analyze_verify_passes_on_both_units_together(rendered):
    done = verify(rendered / UNITS / "hexplore.service", rendered / UNITS / "hexplore-can.service")
    assert done.returncode == 0 and not (done.stdout + done.stderr).strip(), done.stdout + done.stderr


@needs_analyze
@pytest.mark.parametrize("edit", [("WatchdogSec=5s", "WachdogSec=5s"), ("Type=notify", "Type=notifyy"),
                                  ("/.venv/bin/hexplore run", "/.venv/bin/no-such-hexplore run")],
                         ids=["unknown-key", "bad-value", "missing-binary"])
def test_verify_fails_a_broken_unit(rendered, tmp_path, edit):
    broken = tmp_path / "hexplore.service"
    text = (rendered / UNITS / "hexplore.service").read_text()
    assert edit[0] in text
    broken.write_text(text.replace(edit[0], edit[1]))
    done = verify(broken)
    assert done.returncode != 0 or (done.stdout + done.stderr).strip()


@pytest.mark.skipif(shutil.which("systemd-sysusers") is None, reason="systemd-sysusers is not installed")
def test_the_sysusers_file_creates_the_service_user(rendered):
    done = subprocess.run(["systemd-sysusers", f"--root={rendered}", "--dry-run",
                           str(rendered / "etc/sysusers.d/hexplore.conf")], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    assert "hexplore" in done.stdout + done.stderr and "Creating" in done.stdout + done.stderr, done.stderr


def test_dry_run_prints_the_units_and_writes_nothing(tmp_path):
    done = install(tmp_path, "--dry-run")
    assert done.returncode == 0, done.stderr
    assert list(tmp_path.iterdir()) == []
    out = done.stdout
    assert f"# --- would write {tmp_path / UNITS / 'hexplore.service'}" in out
    assert f"# --- would write {tmp_path / UNITS / 'hexplore-can.service'}" in out
    assert f"ExecStart={VENV}/bin/hexplore run --config {CONFIG}" in out
    assert "would stage under" in out


def test_another_user(tmp_path):
    done = install(tmp_path, "--user", "robot")
    assert done.returncode == 0, done.stderr
    service = (tmp_path / UNITS / "hexplore.service").read_text()
    assert values(service, "Service", "User") == ["robot"] and values(service, "Service", "Group") == ["robot"]
    assert (tmp_path / "etc/sysusers.d/hexplore.conf").read_text().rstrip().endswith(
        'u robot - "hexplore exploration runtime" /var/lib/hexplore')


def test_refusals_are_one_line_exit_1(tmp_path):
    empty_venv = tmp_path / "venv"
    (empty_venv / "bin").mkdir(parents=True)
    line = assert_clean_error(run_cli("install-service", "--prefix", str(tmp_path / "p"), "--venv", str(empty_venv),
                                      "--config", str(CONFIG)))
    assert "no executable bin/hexplore" in line
    line = assert_clean_error(install(tmp_path / "p", "--config", str(tmp_path / "nope.toml")))
    assert "nope.toml: no such file" in line
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    for flags in ([], ["--dry-run"]):
        line = assert_clean_error(install(blocker / "root", *flags))
        assert "is not a directory" in line or "not writable" in line, line
    junk = tmp_path / "junk.toml"
    junk.write_text("[lidar\n")
    assert_clean_error(install(tmp_path / "p", "--config", str(junk)))
    assert "--user" in assert_clean_error(install(tmp_path / "p", "--user", "Root Admin"))
    spaced = tmp_path / "a b.toml"
    shutil.copy(CONFIG, spaced)
    assert "cannot go into a unit file" in assert_clean_error(install(tmp_path / "p", "--config", str(spaced)))
    assert not (tmp_path / "p").exists()
