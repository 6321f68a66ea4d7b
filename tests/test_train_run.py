"""The trainer end to end on the two fixture maps: smoke run, determinism, resume, export, CLI errors."""
from __future__ import annotations

import csv
import dataclasses
from pathlib import Path

import pytest
import torch

from export.dqn import profile
from export.network import NetConfig, QNetwork
from export.onnx_export import export_checkpoint
from export.trainer import Trainer, TrainError, TrainOptions, load_checkpoint
from tests.conftest import assert_clean_error, run_cli

MAPS = Path(__file__).resolve().parent / "fixtures" / "maps"
torch.set_num_threads(1)


def _opts(out: Path, steps: int = 200, resume: bool = False, **dqn) -> TrainOptions:
    cfg = dataclasses.replace(profile("budget"), total_steps=steps, learn_start=48, capacity=600, batch=16,
                              demo_steps=24, pretrain_updates=8, eval_every=200, checkpoint_every=100,
                              eps_decay_steps=400, **dqn)
    return TrainOptions(out, cfg, NetConfig("small", dueling=True), maps_dir=MAPS, seed=5, resume=resume,
                        eval_maps=2, device="cpu", progress=False)


def _rows(path: Path) -> list[dict]:
    with path.open() as fh:
        return list(csv.DictReader(fh))


@pytest.fixture(scope="module")
def run200(tmp_path_factory):
    out = tmp_path_factory.mktemp("run200")
    summary = Trainer(_opts(out)).run()
    return out, summary


def test_smoke_run_writes_logs_checkpoints_and_curves(run200):
    out, summary = run200
    assert summary["env_steps"] == 200 and summary["episodes"] > 5
    assert 8 + 10 < summary["updates"] <= 8 + 200 // 4          # pre-training, then one per 4 steps
    for name in ("latest.pt", "best.pt", "train_log.csv", "eval_log.csv", "curves.png", "demos.npz"):
        assert (out / name).exists(), name
    rows = _rows(out / "train_log.csv")
    assert len(rows) == summary["episodes"]
    assert [int(r["env_steps"]) for r in rows] == sorted(int(r["env_steps"]) for r in rows)
    assert {"epsilon", "loss", "episode_reward", "episode_coverage", "dist_to_95"} <= set(rows[0])
    assert any(r["loss"] not in ("", "nan") for r in rows)
    ev = _rows(out / "eval_log.csv")
    assert [int(r["env_steps"]) for r in ev] == [200] and all(int(r["maps"]) == 2 for r in ev)
    assert 0 < float(ev[-1]["median_coverage"]) <= 1
    assert (out / "latest.pt").stat().st_size < 30_000_000
    ck = load_checkpoint(out / "latest.pt")
    assert ck["counters"]["env_steps"] == 200 and ck["meta"]["options"]["n_step"] == 3
    assert ck["meta"]["options"]["demos"] is True and ck["meta"]["options"]["dueling"] is True


def test_same_seed_same_weights(run200, tmp_path):
    out, summary = run200
    again = Trainer(_opts(tmp_path)).run()
    assert again["updates"] == summary["updates"]
    a, b = load_checkpoint(out / "latest.pt"), load_checkpoint(tmp_path / "latest.pt")
    for k in a["online"]:
        assert torch.equal(a["online"][k], b["online"][k]), k
    la = [r["loss"] for r in _rows(out / "train_log.csv")]
    assert la == [r["loss"] for r in _rows(tmp_path / "train_log.csv")]
    torch.manual_seed(5)                                       # the weights the run started from: it learned
    start = QNetwork(NetConfig("small", dueling=True)).state_dict()
    assert not all(torch.equal(a["online"][k], start[k]) for k in start)


def test_resume_continues_counters_and_logs(tmp_path):
    first = Trainer(_opts(tmp_path, steps=100)).run()
    with pytest.raises(TrainError, match="--resume"):
        Trainer(_opts(tmp_path, steps=200))
    before = load_checkpoint(tmp_path / "latest.pt")
    t = Trainer(_opts(tmp_path, steps=200, resume=True))
    assert t.counters["env_steps"] == 100 and t.counters["pretrained"] and len(t.replay) == 0
    for k, v in before["online"].items():
        assert torch.equal(t.agent.online.state_dict()[k], v)
    second = t.run()
    assert second["env_steps"] == 200 and second["episodes"] > first["episodes"]
    assert second["updates"] > first["updates"]                        # refilled, then learned again
    rows = _rows(tmp_path / "train_log.csv")
    assert len(rows) == second["episodes"] and int(rows[-1]["env_steps"]) <= 200


def test_export_checkpoint_parity_and_metadata(run200, tmp_path):
    out, _ = run200
    result = export_checkpoint(out / "latest.pt", tmp_path / "m.onnx")
    assert result.max_abs_diff_q <= 1e-5 and result.steps_checked >= 1
    import onnx
    from runtime.policy.actions import action_table
    from runtime.policy.model_meta import check_metadata, parse_metadata
    from runtime.policy.observation import ObservationSpec
    doc = parse_metadata({p.key: p.value for p in onnx.load(str(result.path)).metadata_props})
    check_metadata(doc, ObservationSpec(), action_table("rings"))
    tr = doc["training"]
    assert tr["profile"] == "budget" and tr["env_steps"] == 200 and tr["options"]["n_step"] == 3
    assert tr["validation"]["maps"] == 2 and doc["network"]["arch"] == "small" and doc["network"]["dueling"]


def test_cli_bad_input_is_one_line(tmp_path):
    assert_clean_error(run_cli("train", "--profile", "nope", "--out", str(tmp_path / "a")))
    assert_clean_error(run_cli("train", "--out", str(tmp_path / "b"), "--maps", str(tmp_path / "missing")))
    for bad in (("0.1", "0.5", "100"), ("1.5", "0.1", "100"), ("0.5", "0.1", "0"), ("0.5", "0.1", "2.5")):
        line = assert_clean_error(run_cli("train", "--out", str(tmp_path / "c"), "--epsilon", *bad))
        assert "--epsilon" in line
    assert not (tmp_path / "c").exists()
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"\x00not a checkpoint" * 10)
    assert_clean_error(run_cli("export", str(junk), "--out", str(tmp_path / "x.onnx")))
    assert not (tmp_path / "x.onnx").exists()


def test_corrupt_checkpoint_on_resume_is_refused(tmp_path):
    (tmp_path / "latest.pt").write_bytes(b"garbage")
    with pytest.raises(TrainError, match="not a readable checkpoint"):
        Trainer(_opts(tmp_path, resume=True))
    torch.save({"format": "something-else"}, tmp_path / "latest.pt")
    with pytest.raises(TrainError, match="not a hexplore training checkpoint"):
        Trainer(_opts(tmp_path, resume=True))


@pytest.mark.slow          # three fresh interpreters importing torch: ~18 s of CPU
def test_cli_train_then_export(tmp_path):
    out = tmp_path / "run"
    proc = run_cli("train", "--profile", "budget", "--out", str(out), "--maps", str(MAPS), "--steps", "30",
                   "--demo-steps", "10", "--pretrain-updates", "2", "--eval-every", "0", "--no-progress",
                   "--no-gru", "--seed", "2", "--epsilon", "0.3", "0.1", "20", timeout=240)
    assert proc.returncode == 0, proc.stderr[-800:]
    assert '"env_steps": 30' in proc.stdout and (out / "latest.pt").exists()
    import csv
    for row in csv.DictReader(open(out / "train_log.csv")):       # the schedule asked for, not the profile's
        steps = int(row["env_steps"])
        assert float(row["epsilon"]) == pytest.approx(max(0.1, 0.3 - 0.2 * steps / 20), abs=0.011)   # +-1 step
    line = assert_clean_error(run_cli("train", "--out", str(out), "--maps", str(MAPS), "--steps", "40"))
    assert "--resume" in line
    model = tmp_path / "m.onnx"
    proc = run_cli("export", str(out / "latest.pt"), "--out", str(model))
    assert proc.returncode == 0 and "onnx.checker ok" in proc.stdout, proc.stderr[-800:]
    import onnx
    doc = __import__("json").loads(onnx.load(str(model)).metadata_props[0].value)
    assert doc["hidden_size"] == 1 and doc["network"]["gru"] is False and doc["training"]["env_steps"] == 30
