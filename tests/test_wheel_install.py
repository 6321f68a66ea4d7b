"""A plain (non-editable) install, as the robot gets it: the wheel carries the systemd units and the configs, and
`hexplore install-service` renders the units from the install's own copy, with no checkout beside it."""
from __future__ import annotations

import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

from tests.conftest import REPO

UNITS = ("hexplore.service", "hexplore-can.service", "hexplore.sysusers.conf", "hexplore.sysctl.conf")


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("wheel")
    source = tmp_path_factory.mktemp("source")     # a copy: setuptools writes build/ and *.egg-info beside the source
    for name in ("pyproject.toml", "README.md", "LICENSE"):
        shutil.copy2(REPO / name, source / name)
    for name in ("runtime", "drivers", "export", "systemd", "configs"):
        shutil.copytree(REPO / name, source / name, ignore=shutil.ignore_patterns("__pycache__", "*.nbi", "*.nbc"))
    done = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q",
                           "-w", str(out), str(source)], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    return next(out.glob("hexplore-*.whl"))


def test_the_wheel_carries_the_units_and_the_configs(wheel):
    names = zipfile.ZipFile(wheel).namelist()
    data = [n.split(".data/data/", 1)[1] for n in names if ".data/data/" in n]
    assert {f"share/hexplore/systemd/{u}" for u in UNITS} <= set(data)
    assert "share/hexplore/configs/robot.toml" in data
    assert not any(n.startswith(("tests/", "systemd/")) for n in names)


def test_install_service_renders_from_a_plain_install(wheel, tmp_path):
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True, timeout=120)
    site = Path(subprocess.run([str(venv / "bin" / "python"), "-c", "import sysconfig; print(sysconfig.get_paths()"
                                "['purelib'])"], capture_output=True, text=True, check=True).stdout.strip())
    # --ignore-installed: without it pip uninstalls this environment's own (editable) hexplore first.
    # The dependencies come from this test's own environment, appended after the new venv's site-packages
    (site / "deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    ours = Path(sys.prefix, "bin", "hexplore")
    had = ours.exists()
    done = subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "--ignore-installed", "-q",
                           "--prefix", str(venv), str(wheel)], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert ours.exists() == had                                  # this environment's own install is untouched
    assert (venv / "share" / "hexplore" / "systemd" / "hexplore.service").is_file()
    config = venv / "share" / "hexplore" / "configs" / "robot.toml"
    exe = venv / "bin" / "hexplore"
    exe.write_text(f"#!{venv / 'bin' / 'python'}\nfrom runtime.cli import main\nraise SystemExit(main())\n")
    exe.chmod(0o755)
    probe = subprocess.run([str(venv / "bin" / "python"), "-c", "import runtime, sys; print(runtime.__file__)"],
                           capture_output=True, text=True, cwd=tmp_path, check=True)
    assert probe.stdout.startswith(str(site))                  # the installed copy, not this checkout
    done = subprocess.run([str(exe), "install-service", "--dry-run", "--prefix", str(tmp_path / "root"),
                           "--venv", str(venv), "--config", str(config)],
                          capture_output=True, text=True, cwd=tmp_path, timeout=120)
    assert done.returncode == 0, done.stderr
    assert f"ExecStart={exe} run --config {config}" in done.stdout
    assert "hexplore-can.service" in done.stdout
