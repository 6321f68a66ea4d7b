"""The package as shipped: the wheel contains the models, the systemd units and the configs, installs offline, one
decision runs from it, and `hexplore install-service` renders the units from the installed copy (no checkout).

The wheel is built from a copy of the working tree (build artefacts never land in the shared checkout) with
``--no-build-isolation`` (offline). The fresh venv has no pip and no packages of its own: pip installs the wheel
into it with ``--no-deps``, and a ``.pth`` line makes our .venv's site-packages (numpy, onnxruntime, ...)
importable *after* its own -- a bare path, so the .venv's editable-install hook (a .pth inside that folder) is not
run and ``runtime`` resolves to the installed copy, which the test asserts.
"""
from __future__ import annotations

import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
MODEL = "runtime/models/hexplore_untrained.onnx"


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    src = tmp_path_factory.mktemp("src")
    for name in ("pyproject.toml", "README.md", "LICENSE"):
        shutil.copy2(REPO / name, src / name)
    for name in ("runtime", "drivers", "export", "systemd", "configs"):
        shutil.copytree(REPO / name, src / name, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    dist = src / "dist"
    out = subprocess.run([sys.executable, "-m", "pip", "wheel", ".", "--no-deps", "--no-build-isolation", "-q",
                          "-w", str(dist)], cwd=src, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-1500:]
    (whl,) = dist.glob("hexplore-*.whl")
    return whl


def test_wheel_contains_the_models_and_entry_points(wheel):
    with zipfile.ZipFile(wheel) as z:
        names = set(z.namelist())
        shipped = z.read(MODEL)
        eps = next(z.read(n).decode() for n in names if n.endswith(".dist-info/entry_points.txt"))
    assert MODEL in names and shipped == (REPO / MODEL).read_bytes()
    assert "export/commands.py" in names and "runtime/policy/model_meta.py" in names
    assert "train = export.commands:register" in eps and "sim = drivers.sim.harness.commands:register" in eps


DECIDE = r"""
import json, sys
import numpy as np
import runtime
from runtime.policy.config import PolicyConfig
from runtime.policy.session import UNTRAINED_MODEL, PolicySession
session = PolicySession(UNTRAINED_MODEL, PolicyConfig(layout="rings"))
q, h = session.run(np.full((84, 84), 127, np.uint8))
mask = np.zeros(81, bool); mask[[3, 30, 60]] = True
print(json.dumps({"runtime": runtime.__file__, "model": str(UNTRAINED_MODEL), "hidden": session.hidden_size,
                  "action": int(np.argmax(np.where(mask, q, -np.inf))), "torch": "torch" in sys.modules}))
"""


def install(wheel: Path, tmp_path: Path) -> Path:
    """A fresh venv with the wheel installed and our .venv's packages importable after its own; returns the venv."""
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True, timeout=60)
    py = venv / "bin" / "python"
    out = subprocess.run([sys.executable, "-m", "pip", "--python", str(py), "install", "--no-deps", "--no-index",
                          "-q", str(wheel)], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-1500:]
    purelib = subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                             capture_output=True, text=True, check=True).stdout.strip()
    Path(purelib, "zz_hexplore_deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    return venv


def test_installed_wheel_runs_one_decision(wheel, tmp_path):
    venv = install(wheel, tmp_path)
    py = venv / "bin" / "python"
    run = subprocess.run([str(py), "-c", DECIDE], capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert run.returncode == 0, run.stderr[-1500:]
    import json
    result = json.loads(run.stdout.strip().splitlines()[-1])
    assert result["runtime"].startswith(str(venv)) and result["model"].startswith(str(venv))
    assert result["action"] in (3, 30, 60) and result["hidden"] == 128
    assert result["torch"] is False
    cli = subprocess.run([str(venv / "bin" / "hexplore"), "--help"], capture_output=True, text=True, timeout=120,
                         cwd=tmp_path)
    assert cli.returncode == 0 and "train" in cli.stdout and "export" in cli.stdout, cli.stderr[-800:]


UNITS = ("hexplore.service", "hexplore-can.service", "hexplore.sysusers.conf", "hexplore.sysctl.conf")


def test_the_wheel_carries_the_units_and_the_configs(wheel):
    names = zipfile.ZipFile(wheel).namelist()
    data = {n.split(".data/data/", 1)[1] for n in names if ".data/data/" in n}
    assert {f"share/hexplore/systemd/{u}" for u in UNITS} <= data
    assert "share/hexplore/configs/robot.toml" in data
    assert not any(n.startswith(("tests/", "systemd/", "configs/")) for n in names)


def test_install_service_renders_the_units_from_the_installed_copy(wheel, tmp_path):
    venv = install(wheel, tmp_path)
    assert (venv / "share" / "hexplore" / "systemd" / "hexplore.service").is_file()
    config = venv / "share" / "hexplore" / "configs" / "robot.toml"
    exe = venv / "bin" / "hexplore"
    done = subprocess.run([str(exe), "install-service", "--dry-run", "--prefix", str(tmp_path / "root"),
                           "--venv", str(venv), "--config", str(config)],
                          capture_output=True, text=True, cwd=tmp_path, timeout=120)
    assert done.returncode == 0, done.stderr
    assert f"ExecStart={exe} run --config {config}" in done.stdout
    assert "hexplore-can.service" in done.stdout
