"""The learner: DQN with masked Double-DQN targets, n-step returns, Huber loss, soft target updates and DQfD.

Choices and why (../shared/docs/learning-on-a-cpu-budget.md has the measurements):
- **Masked targets.** The env hands an 81-action validity mask with every observation; the replay stores it and
  the Double-DQN target takes the online net's argmax over the *next state's valid actions only* (evaluated by the
  target net). Invalid actions are never taken by the acting policy either (masked epsilon-greedy: random among
  valid), so their Q-values are never trained and must not leak into the bootstrap. When no action is valid the
  env rescues whatever is chosen, and the max falls back to all actions.
- **Eval mode** (no dropout) for acting and for both bootstrap forwards: dropout noise in targets is variance the
  learner cannot average out; dropout is on only in the online forward that is trained.
- **GRU with stored hidden states, single-step updates.** The robot-centred crop of the accumulated map is nearly
  Markov (the map *is* the memory), so the GRU adds a little context, not the state itself. The state the agent had
  when it acted is stored with each transition (and the next state's with its successor), and updates are
  single-step from those: R2D2 sequences (16 x 13 frames, 4 burn-in) cost ~2.2 x a 64-transition update on this
  CPU for a small expected gain. The stale-state error is the price; the no-GRU ablation (``--no-gru``) measures
  whether the GRU earns its keep.
- **DQfD** (Hester et al. 2018): demonstrations recorded by driving the env with ``env.expert_action("nearest")``
  / ``"frontier"``, a large-margin loss ``max_a [Q(s,a) + l(a_E, a)] - Q(s, a_E)`` (l = margin off the expert's
  action, max over valid actions) on the demo samples only, whose weight halves every ``margin_half_life``
  updates, and a permanent demo share of every batch; a pre-training phase on demos alone starts the policy at the
  experts' level instead of random.
"""
from __future__ import annotations

import copy
from dataclasses import asdict, dataclass

import numpy as np
import torch
import torch.nn.functional as F

from .network import NetConfig, QNetwork


@dataclass(frozen=True)
class DQNConfig:
    profile: str = "budget"
    net: str = "small"                 # default network for the profile (--net overrides)
    total_steps: int = 2_000_000       # env steps
    gamma: float = 0.99
    lr: float = 2.5e-4
    adam_eps: float = 1.5e-4
    batch: int = 64
    learn_start: int = 2_000           # replay observations before learning (also after a resume's refill)
    capacity: int = 100_000
    train_every: int = 4               # env steps per update
    tau: float = 0.01                  # soft target update rate ...
    target_every: int = 1              # ... applied every this many updates
    hard_target_every: int = 0         # > 0: hard copy every this many updates instead of soft updates
    n_step: int = 3
    dueling: bool = True
    prioritized: bool = False
    grad_clip: float = 10.0
    dropout: float = 0.2
    eps_start: float = 1.0
    eps_end: float = 0.05
    eps_decay_steps: int = 250_000
    demos: bool = True
    demo_steps: int = 10_000           # env steps of expert driving, split over demo_experts
    demo_experts: tuple[str, ...] = ("nearest", "frontier")
    demo_share: float = 0.25           # of every batch, permanently
    margin: float = 0.8
    margin_weight: float = 1.0
    margin_half_life: int = 100_000    # updates
    pretrain_updates: int = 5_000      # on demos alone, before the first env step
    eval_every: int = 50_000           # env steps
    checkpoint_every: int = 10_000     # env steps

    def __post_init__(self) -> None:
        if self.n_step < 1 or self.batch < 2 or self.train_every < 1 or self.capacity < self.batch:
            raise ValueError("n_step, batch, train_every and capacity must be positive (capacity >= batch)")
        if not 0 <= self.demo_share < 1 or not 0 < self.gamma <= 1:
            raise ValueError("demo_share must be in [0, 1) and gamma in (0, 1]")

    def options(self) -> dict:
        """The option flags recorded in the checkpoint and the model metadata."""
        return {"double": True, "masked_targets": True, "n_step": self.n_step, "dueling": self.dueling,
                "prioritized": self.prioritized, "demos": self.demos, "gru_training": "stored_state_single_step"}

    def to_dict(self) -> dict:
        d = asdict(self)
        d["demo_experts"] = list(self.demo_experts)
        return d

    def epsilon(self, env_steps: int) -> float:
        frac = min(1.0, env_steps / max(1, self.eps_decay_steps))
        return (1.0 - frac) * self.eps_start + frac * self.eps_end


PROFILES = {
    # Yan et al. 2023's hyper-parameters, plain (masked) Double DQN, Nature-size network.
    "paper": DQNConfig(profile="paper", net="nature", lr=1e-4, adam_eps=1e-8, batch=64, learn_start=10_000,
                       capacity=50_000, train_every=20, tau=0.01, target_every=250, n_step=1, dueling=False,
                       demos=False, pretrain_updates=0, eps_decay_steps=500_000),
    # What learns within ~2 M env steps on two shared cores: small net, dense updates, n-step, dueling, demos.
    "budget": DQNConfig(profile="budget", eps_start=0.5, eps_decay_steps=250_000),
}


def profile(name: str) -> DQNConfig:
    try:
        return PROFILES[name]
    except KeyError:
        raise ValueError(f"unknown profile {name!r} (known: {', '.join(PROFILES)})") from None


# ---------------------------------------------------------------------- pure pieces (tested by hand)
def masked_double_q_target(q_online_next: torch.Tensor, q_target_next: torch.Tensor, next_mask: torch.Tensor,
                           returns: torch.Tensor, discounts: torch.Tensor) -> torch.Tensor:
    """``returns + discounts * Q_target(s', argmax_{a valid in s'} Q_online(s', a))``, per row."""
    valid = next_mask.bool()
    valid = torch.where(valid.any(dim=1, keepdim=True), valid, torch.ones_like(valid))
    best = q_online_next.masked_fill(~valid, float("-inf")).argmax(dim=1, keepdim=True)
    return returns + discounts * q_target_next.gather(1, best)[:, 0]


def margin_loss(q: torch.Tensor, expert_action: torch.Tensor, mask: torch.Tensor, margin: float) -> torch.Tensor:
    """Per-row DQfD large-margin loss ``max_{a valid} [Q(s,a) + l(a_E,a)] - Q(s,a_E)`` (l = margin, 0 at a_E)."""
    valid = mask.bool().clone()
    valid.scatter_(1, expert_action[:, None], True)
    bonus = torch.full_like(q, margin).scatter_(1, expert_action[:, None], 0.0)
    top = (q + bonus).masked_fill(~valid, float("-inf")).max(dim=1).values
    return top - q.gather(1, expert_action[:, None])[:, 0]


def masked_greedy(q: np.ndarray, mask: np.ndarray) -> int:
    valid = np.asarray(mask).astype(bool)
    if not valid.any():
        return int(np.argmax(q))
    return int(np.argmax(np.where(valid, q, -np.inf)))


class Agent:
    """Online and target networks, the optimizer, acting and one update."""

    def __init__(self, cfg: DQNConfig, net_cfg: NetConfig, device: str = "cpu") -> None:
        self.cfg, self.net_cfg, self.device = cfg, net_cfg, torch.device(device)
        self.online = QNetwork(net_cfg).to(self.device)
        self.target = copy.deepcopy(self.online).eval()
        for p in self.target.parameters():
            p.requires_grad_(False)
        self.optimizer = torch.optim.Adam(self.online.parameters(), lr=cfg.lr, eps=cfg.adam_eps)
        self.updates = 0

    @property
    def hidden_size(self) -> int:
        return self.net_cfg.hidden_size

    @torch.no_grad()
    def act(self, frame: np.ndarray, mask: np.ndarray, h: np.ndarray, epsilon: float,
            rng: np.random.Generator) -> tuple[int, np.ndarray, np.ndarray]:
        """(action, h_out, q) by masked epsilon-greedy in eval mode. The GRU always steps (h_out is the state
        after seeing this frame, whichever action is chosen)."""
        self.online.eval()
        f = torch.from_numpy(np.ascontiguousarray(frame, np.uint8).reshape(1, 1, 84, 84)).to(self.device)
        q, h_out = self.online(f, torch.from_numpy(np.asarray(h, np.float32).reshape(1, -1)).to(self.device))
        q = q[0].cpu().numpy()
        valid = np.flatnonzero(np.asarray(mask))
        explore = rng.random() < epsilon
        if explore:
            action = int(rng.choice(valid)) if valid.size else int(rng.integers(len(q)))
        else:
            action = masked_greedy(q, mask)
        return action, h_out[0].cpu().numpy(), q

    def margin_weight(self) -> float:
        return self.cfg.margin_weight * 0.5 ** (self.updates / max(1, self.cfg.margin_half_life))

    def _tensor(self, batch: dict, key: str, dtype=None) -> torch.Tensor:
        t = torch.from_numpy(np.ascontiguousarray(batch[key]))
        return t.to(self.device, dtype) if dtype is not None else t.to(self.device)

    def update(self, batch: dict, is_demo: np.ndarray | None = None) -> dict:
        """One gradient step on ``batch`` (Replay.sample's dict, demo rows flagged by ``is_demo``)."""
        cfg = self.cfg
        frame, next_frame = self._tensor(batch, "frame"), self._tensor(batch, "next_frame")
        h, next_h = self._tensor(batch, "h", torch.float32), self._tensor(batch, "next_h", torch.float32)
        action = self._tensor(batch, "action", torch.int64)
        mask, next_mask = self._tensor(batch, "mask", torch.bool), self._tensor(batch, "next_mask", torch.bool)
        with torch.no_grad():
            self.online.eval()
            q_online_next, _ = self.online(next_frame, next_h)
            q_target_next, _ = self.target(next_frame, next_h)
            y = masked_double_q_target(q_online_next, q_target_next, next_mask,
                                       self._tensor(batch, "ret", torch.float32),
                                       self._tensor(batch, "discount", torch.float32))
        self.online.train()
        q, _ = self.online(frame, h)
        q_sa = q.gather(1, action[:, None])[:, 0]
        weights = self._tensor(batch, "weights", torch.float32)
        td = F.smooth_l1_loss(q_sa, y, reduction="none")
        loss = (weights * td).mean()
        margin_value = 0.0
        if is_demo is not None and is_demo.any() and cfg.margin_weight > 0:
            demo = torch.from_numpy(np.asarray(is_demo, bool)).to(self.device)
            m = margin_loss(q[demo], action[demo], mask[demo], cfg.margin)
            margin_value = float(m.mean().detach())
            loss = loss + self.margin_weight() * m.mean()
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        grad_norm = torch.nn.utils.clip_grad_norm_(self.online.parameters(), cfg.grad_clip)
        self.optimizer.step()
        self.updates += 1
        self._update_target()
        return {"loss": float(loss.detach()), "margin": margin_value, "q_mean": float(q_sa.detach().mean()),
                "grad_norm": float(grad_norm), "td_abs": (q_sa - y).abs().detach().cpu().numpy()}

    @torch.no_grad()
    def _update_target(self) -> None:
        cfg = self.cfg
        if cfg.hard_target_every > 0:
            if self.updates % cfg.hard_target_every == 0:
                self.target.load_state_dict(self.online.state_dict())
        elif self.updates % cfg.target_every == 0:
            for t, o in zip(self.target.parameters(), self.online.parameters()):
                t.lerp_(o, cfg.tau)
