"""The training loop behind ``hexplore train``: rollouts, updates, logs, evaluation, checkpoints.

- Deterministic for a seed on CPU: one torch thread, seeded torch / numpy generators owned by the run (no global
  RNG is read), the env seeded from the same seed.
- Resumable: ``latest.pt`` holds the weights, the optimizer, the generators' states, the counters and the run's
  configuration (<= 30 MB: the Nature net's target weights are stored as float16 to fit). The replay memory is not
  saved (0.7 GB); on resume it is refilled with fresh rollouts of the current policy before learning continues
  (the same ``learn_start`` rule as a fresh run).
- Logs: ``train_log.csv`` (one row per episode), ``eval_log.csv`` (one row per evaluation), ``curves.png``.
- Evaluation: the greedy policy (eval mode, masked; the env's frontier rescue fires when nothing is valid) on the
  validation maps, one episode each from seeded starts: median path to 95 % coverage and median coverage.
  ``best.pt`` keeps the checkpoint with the most maps reaching 95 %, then the shortest median path.
"""
from __future__ import annotations

import math
import random
import time
from collections import deque
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import torch

from .dqn import Agent, DQNConfig
from .network import NetConfig
from .replay import Replay
from .train_logs import append_csv, plot_curves

CHECKPOINT_LIMIT_BYTES = 30_000_000
TRAIN_FIELDS = ("env_steps", "episodes", "updates", "wall_s", "epsilon", "loss", "margin", "q_mean",
                "episode_reward", "episode_coverage", "episode_path_m", "episode_steps", "dist_to_95",
                "rescues", "collision", "invalid_steps", "termination", "map", "steps_per_s")
EVAL_FIELDS = ("env_steps", "episodes", "updates", "wall_s", "maps", "reached_95", "median_dist_to_95",
               "median_coverage", "mean_reward", "mean_path_m")


class TrainError(ValueError):
    """A user-facing failure (bad folder, corrupt checkpoint); one line."""


@dataclass(frozen=True)
class TrainOptions:
    out_dir: Path
    dqn: DQNConfig
    net: NetConfig
    layout: str = "rings"
    maps_dir: Path | None = None
    seed: int = 0
    resume: bool = False
    eval_maps: int = 30
    device: str = "auto"
    progress: bool = True
    env_overrides: dict = field(default_factory=dict)     # EnvConfig fields (tests shorten episodes)


def pick_device(name: str) -> str:
    if name == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    return name


def load_checkpoint(path: Path) -> dict:
    path = Path(path)
    if not path.is_file():
        raise TrainError(f"{path}: no such checkpoint")
    try:
        ck = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as exc:  # torch raises many kinds for a truncated / foreign file
        raise TrainError(f"{path}: not a readable checkpoint ({type(exc).__name__})") from None
    if not isinstance(ck, dict) or ck.get("format") != "hexplore-dqn-1":
        raise TrainError(f"{path}: not a hexplore training checkpoint")
    return ck


class Trainer:
    def __init__(self, opts: TrainOptions, make_env=None) -> None:
        from .env import EnvConfig, ExploreEnv, map_splits
        from .env_maps import MapsError
        torch.set_num_threads(1)
        self.opts, self.cfg = opts, opts.dqn
        self.out = Path(opts.out_dir)
        try:
            splits = map_splits(opts.maps_dir)
        except MapsError as exc:
            raise TrainError(str(exc)) from None
        self.train_maps = splits["train"]
        self.val_is_train = not splits["validation"]          # a folder without validation maps: evaluate on train
        self.val_maps = (splits["validation"] or splits["train"])[: opts.eval_maps]
        self.env_config = replace(EnvConfig(layout=opts.layout), **opts.env_overrides)
        make_env = make_env or (lambda maps, seed: ExploreEnv(maps, self.env_config, seed=seed))
        self.make_env = make_env
        self.device = pick_device(opts.device)
        torch.manual_seed(opts.seed)
        self.agent = Agent(self.cfg, opts.net, self.device)
        self.rng = np.random.default_rng(opts.seed)
        self.py_rng = random.Random(opts.seed)
        self.counters = {"env_steps": 0, "episodes": 0, "updates": 0, "wall_s": 0.0, "pretrained": False}
        self.best = None
        self.validation = None
        self.probe = deque(maxlen=16)
        H = self.agent.hidden_size
        self.replay = Replay(self.cfg.capacity, H, self.cfg.n_step, self.cfg.gamma, self.cfg.prioritized)
        self.demos = Replay(max(self.cfg.demo_steps * 2 + 8, 16), H, self.cfg.n_step, self.cfg.gamma) \
            if self.cfg.demos else None
        self.out.mkdir(parents=True, exist_ok=True)
        if opts.resume:
            if (self.out / "latest.pt").exists():
                self._restore(load_checkpoint(self.out / "latest.pt"))
        elif (self.out / "latest.pt").exists():
            raise TrainError(f"{self.out}: holds a run already (use --resume, or another --out)")
        self._eval_env = None
        self.env = make_env(self.train_maps, opts.seed + 1000 * self.counters["episodes"])

    # ------------------------------------------------------------------ checkpoints
    def meta(self) -> dict:
        from runtime.policy.observation import ObservationSpec
        from .onnx_export import git_commit
        return {"profile": self.cfg.profile, "options": self.cfg.options(), "dqn": self.cfg.to_dict(),
                "layout": self.opts.layout, "seed": self.opts.seed, "commit": git_commit(),
                "observation": ObservationSpec(window_m=self.env_config.window_m).to_dict(),
                "maps": {"train": len(self.train_maps), "validation": [p.stem for p in self.val_maps],
                         "dir": str(self.opts.maps_dir or "")},
                "env": {k: v for k, v in vars(self.env_config).items() if isinstance(v, (int, float, str, bool))}}

    def save(self, name: str = "latest.pt") -> Path:
        ck = {"format": "hexplore-dqn-1", "meta": self.meta(), "net_config": asdict_net(self.opts.net),
              **pack_agent(self.agent), "counters": dict(self.counters),
              "agent_updates": self.agent.updates, "best": self.best, "validation": self.validation,
              "rng": {"numpy": self.rng.bit_generator.state, "python": self.py_rng.getstate(),
                      "torch": torch.get_rng_state()},
              "probe_frames": np.stack(list(self.probe)) if self.probe else None}
        path = self.out / name
        tmp = path.with_name(path.name + ".tmp")
        torch.save(ck, tmp)
        tmp.replace(path)
        return path

    def _restore(self, ck: dict) -> None:
        if ck["net_config"] != asdict_net(self.opts.net) or ck["meta"]["profile"] != self.cfg.profile \
                or ck["meta"]["layout"] != self.opts.layout:
            raise TrainError(f"{self.out / 'latest.pt'}: made with another profile, network or layout "
                             f"({ck['meta']['profile']}, {ck['net_config']['arch']}, {ck['meta']['layout']})")
        unpack_agent(self.agent, ck)
        self.agent.updates = int(ck["agent_updates"])
        self.counters.update(ck["counters"])
        self.best, self.validation = ck.get("best"), ck.get("validation")
        self.rng.bit_generator.state = ck["rng"]["numpy"]
        self.py_rng.setstate(ck["rng"]["python"])
        torch.set_rng_state(ck["rng"]["torch"])
        if ck.get("probe_frames") is not None:
            self.probe.extend(ck["probe_frames"])

    # ------------------------------------------------------------------ learning
    def _batch(self) -> tuple[dict, np.ndarray | None]:
        """Agent rows last; with demos on, ``demo_share`` of the rows are demos (all of them in pre-training)."""
        cfg = self.cfg
        if self.demos is None or len(self.demos) < cfg.n_step + 2:
            return self.replay.sample(cfg.batch, self.rng), None
        n_demo = int(round(cfg.batch * cfg.demo_share)) if len(self.replay) >= cfg.learn_start else cfg.batch
        parts = [self.demos.sample(n_demo, self.rng)] if n_demo else []
        if cfg.batch - n_demo:
            parts.append(self.replay.sample(cfg.batch - n_demo, self.rng))
        batch = {k: np.concatenate([p[k] for p in parts]) for k in parts[0] if k != "slots"}
        batch["agent_slots"] = parts[-1]["slots"] if n_demo < cfg.batch else np.zeros(0, np.int64)
        return batch, np.arange(cfg.batch) < n_demo

    def _learn(self) -> dict:
        batch, is_demo = self._batch()
        stats = self.agent.update(batch, is_demo)
        if self.cfg.prioritized:
            slots = batch["slots"] if is_demo is None else batch["agent_slots"]
            if len(slots):
                self.replay.update_priorities(slots, stats["td_abs"][len(stats["td_abs"]) - len(slots):])
        self.counters["updates"] += 1
        return stats

    def _prepare_demos(self) -> None:
        from tqdm import tqdm
        from .demos import collect_demos, demo_key, load_demos, save_demos
        cfg = self.cfg
        key = demo_key(steps=cfg.demo_steps, experts=cfg.demo_experts, seed=self.opts.seed, n=cfg.n_step,
                       gamma=cfg.gamma, maps=[p.name for p in self.train_maps], layout=self.opts.layout,
                       hidden=self.agent.hidden_size, env=self.meta()["env"])
        path = self.out / "demos.npz"
        stats = load_demos(path, self.demos, key)
        if stats is None:
            env = self.make_env(self.train_maps, self.opts.seed + 7)
            with tqdm(total=cfg.demo_steps, desc="demos", unit="step", disable=not self.opts.progress) as bar:
                stats = collect_demos(env, self.agent, cfg.demo_steps, cfg.demo_experts, self.demos,
                                      self.opts.seed + 7, progress=bar.update)
            save_demos(path, self.demos, key, stats)
        self.demo_stats = stats
        if not self.counters["pretrained"]:
            with tqdm(total=cfg.pretrain_updates, desc="pretrain", unit="upd", disable=not self.opts.progress) as bar:
                for _ in range(cfg.pretrain_updates):
                    s = self._learn()
                    bar.update(1)
                    if self.counters["updates"] % 50 == 0:
                        bar.set_postfix_str(f"loss {s['loss']:.4f} margin {s['margin']:.3f}", refresh=False)
            self.counters["pretrained"] = True

    # ------------------------------------------------------------------ evaluation
    def evaluate(self) -> dict:
        if self._eval_env is None:
            self._eval_env = self.make_env(self.val_maps, self.opts.seed + 99)
        env = self._eval_env
        rng = np.random.default_rng(0)
        rows = []
        for i, path in enumerate(self.val_maps):
            obs, info = env.reset(seed=self.opts.seed * 7919 + i, options={"map": path})
            h = np.zeros(self.agent.hidden_size, np.float32)
            total, done = 0.0, False
            while not done:
                action, h, _ = self.agent.act(obs["frame"], obs["mask"], h, 0.0, rng)
                obs, r, term, trunc, info = env.step(action)
                total += r
                done = term or trunc
            rows.append((info["dist_to_95"], info["coverage"], total, info["total_path_m"]))
        reached = [d for d, *_ in rows if d is not None]
        return {"maps": len(rows), "reached_95": len(reached),
                "median_dist_to_95": float(np.median(reached)) if reached else math.nan,
                "median_coverage": float(np.median([c for _, c, _, _ in rows])),
                "mean_reward": float(np.mean([t for *_, t, _ in rows])),
                "mean_path_m": float(np.mean([p for *_, p in rows]))}

    def _eval_and_log(self) -> None:
        result = self.evaluate()
        self.validation = {**result, "env_steps": self.counters["env_steps"]}
        self._csv("eval_log.csv", EVAL_FIELDS, {**self._now(), **result})
        score = (result["reached_95"], -(result["median_dist_to_95"] if result["reached_95"] else math.inf))
        if self.best is None or tuple(score) > tuple(self.best["score"]):
            self.best = {"score": list(score), **self.validation}
            self.save("best.pt")
        plot_curves(self.out)

    # ------------------------------------------------------------------ logs
    def _now(self) -> dict:
        c = self.counters
        return {"env_steps": c["env_steps"], "episodes": c["episodes"], "updates": c["updates"],
                "wall_s": round(c["wall_s"], 2)}

    def _csv(self, name: str, fields: tuple, row: dict) -> None:
        append_csv(self.out / name, fields, row)

    # ------------------------------------------------------------------ the loop
    def run(self) -> dict:
        from tqdm import tqdm
        cfg, c = self.cfg, self.counters
        t0 = time.perf_counter() - c["wall_s"]
        if self.demos is not None:
            self._prepare_demos()
            c["wall_s"] = time.perf_counter() - t0
        bar = tqdm(total=cfg.total_steps, initial=c["env_steps"], disable=not self.opts.progress, desc="train",
                   unit="step", dynamic_ncols=True, smoothing=0.05)
        env, rng = self.env, self.rng
        obs, _ = env.reset(seed=self.opts.seed + 1000 * c["episodes"])
        h = np.zeros(self.agent.hidden_size, np.float32)
        ep = {"reward": 0.0, "steps": 0, "invalid": 0}
        losses, margins, qs = [], [], []
        last_t, last_steps = time.perf_counter(), c["env_steps"]
        sps, last_loss = 0.0, math.nan
        try:
            while c["env_steps"] < cfg.total_steps:
                eps = cfg.epsilon(c["env_steps"])
                action, h_out, _ = self.agent.act(obs["frame"], obs["mask"], h, eps, rng)
                nobs, reward, term, trunc, info = env.step(action)
                self.replay.add(obs["frame"], obs["mask"], h, action, reward, term, trunc,
                                nobs["frame"], nobs["mask"], h_out)
                c["env_steps"] += 1
                ep["reward"] += reward
                ep["steps"] += 1
                ep["invalid"] += int(info["invalid"])
                if c["env_steps"] % 997 == 1:
                    self.probe.append(obs["frame"][0].copy())
                obs, h = nobs, h_out
                if len(self.replay) >= cfg.learn_start and c["env_steps"] % cfg.train_every == 0:
                    s = self._learn()
                    losses.append(s["loss"]), margins.append(s["margin"]), qs.append(s["q_mean"])
                bar.update(1)
                if term or trunc:
                    c["episodes"] += 1
                    c["wall_s"] = time.perf_counter() - t0
                    now = time.perf_counter()
                    if now - last_t > 5.0:
                        sps, last_t, last_steps = (c["env_steps"] - last_steps) / (now - last_t), now, c["env_steps"]
                    row = {**self._now(), "epsilon": eps, "loss": _mean(losses), "margin": _mean(margins),
                           "q_mean": _mean(qs), "episode_reward": ep["reward"], "episode_coverage": info["coverage"],
                           "episode_path_m": info["total_path_m"], "episode_steps": ep["steps"],
                           "dist_to_95": info["dist_to_95"], "rescues": info.get("rescues", 0),
                           "collision": int(info["collision"]), "invalid_steps": ep["invalid"],
                           "termination": info.get("termination"), "map": info["map"], "steps_per_s": sps}
                    self._csv("train_log.csv", TRAIN_FIELDS, row)
                    last_loss = _mean(losses) if losses else last_loss
                    bar.set_postfix_str(f"eps {eps:.3f} loss {last_loss:.4f} R {ep['reward']:+.2f} "
                                        f"cov {info['coverage']:.2f}", refresh=False)
                    losses, margins, qs = [], [], []
                    ep = {"reward": 0.0, "steps": 0, "invalid": 0}
                    obs, _ = env.reset()
                    h = np.zeros(self.agent.hidden_size, np.float32)
                if c["env_steps"] % cfg.checkpoint_every == 0:
                    c["wall_s"] = time.perf_counter() - t0
                    self.save()
                if cfg.eval_every > 0 and c["env_steps"] % cfg.eval_every == 0:
                    c["wall_s"] = time.perf_counter() - t0
                    self._eval_and_log()
        finally:
            c["wall_s"] = time.perf_counter() - t0
            self.save()
            bar.close()
        return {**self._now(), "validation": self.validation, "best": self.best}


def pack_agent(agent: Agent) -> dict:
    """Weights and optimizer for a checkpoint within CHECKPOINT_LIMIT_BYTES. The online weights and Adam's second
    moments are always exact float32. When four float32 copies of the net would not fit (the Nature net: 2.29 M
    parameters, 36.6 MB), the target is stored as a float16 *difference* from the online net (soft updates keep
    it small, so the round trip is ~1e-3 of that difference) and Adam's first moments as float16."""
    n = sum(p.numel() for p in agent.online.parameters())
    compact = n * 4 * 4 > CHECKPOINT_LIMIT_BYTES * 0.9
    online = {k: v.detach().cpu().clone() for k, v in agent.online.state_dict().items()}
    opt = agent.optimizer.state_dict()
    if not compact:
        return {"online": online, "target": agent.target.state_dict(), "optimizer": opt, "compact": False}
    target = {k: ((v.detach().cpu() - online[k]).half() if v.is_floating_point() else v)
              for k, v in agent.target.state_dict().items()}
    opt = {"param_groups": opt["param_groups"],
           "state": {i: {k: (v.half() if k == "exp_avg" else v) for k, v in st.items()}
                     for i, st in opt["state"].items()}}
    return {"online": online, "target": target, "optimizer": opt, "compact": True}


def unpack_agent(agent: Agent, ck: dict) -> None:
    agent.online.load_state_dict(ck["online"])
    if ck.get("compact"):
        agent.target.load_state_dict({k: (ck["online"][k] + v.float() if v.is_floating_point() else v)
                                      for k, v in ck["target"].items()})
        opt = ck["optimizer"]
        opt = {"param_groups": opt["param_groups"],
               "state": {i: {k: (v.float() if k == "exp_avg" else v) for k, v in st.items()}
                         for i, st in opt["state"].items()}}
    else:
        agent.target.load_state_dict(ck["target"])
        opt = ck["optimizer"]
    agent.optimizer.load_state_dict(opt)


def asdict_net(net: NetConfig) -> dict:
    from dataclasses import asdict
    return asdict(net)


def _mean(values: list) -> float:
    return float(np.mean(values)) if values else math.nan
