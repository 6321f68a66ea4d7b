"""The Q-network: CNN over the 84 x 84 uint8 local map, then a GRU (or none), dropout and 81 Q-values.

Why this shape:
- the paper's framework is a CNN + a recurrent GRU + a dropout layer (Yan et al. 2023, Fig. 4);
- ``nature`` is the Nature-DQN trunk (8x8/4.32 -> 4x4/2.64 -> 3x3/1.64 -> FC 512) with GRU 256: 2.29 M
  parameters; ``small`` (16-32-32 convs, FC 256, GRU 128: 0.58 M) updates ~3x faster on one CPU thread, which
  is what the ``budget`` profile needs to learn within ~2 M env steps on two shared cores;
- the frame is uint8 and scaled by 1/255 *inside* the model, so the exported ONNX graph takes the observation
  builder's bytes as they are (no float preprocessing on the robot that could drift from training's);
- the GRU state is an explicit input and output (``h_in`` / ``h_out``, batch x H): the runtime carries it
  between decisions and the learner stores it per transition; ``gru=False`` (the ablation) keeps the same
  interface with H = 1 and returns ``h_in * 0``, so both variants export to the same model contract;
- an optional dueling head (value + advantage - mean advantage) costs almost nothing and helps when many of
  the 81 actions are equivalent.
"""
from __future__ import annotations

import time
from dataclasses import asdict, dataclass

import torch
from torch import nn

from runtime.policy.actions import N_ACTIONS

FRAME = 84
ARCHS = {
    # convs (channels, kernel, stride), FC width, GRU hidden size
    "nature": (((32, 8, 4), (64, 4, 2), (64, 3, 1)), 512, 256),
    "small": (((16, 8, 4), (32, 4, 2), (32, 3, 1)), 256, 128),
}


@dataclass(frozen=True)
class NetConfig:
    arch: str = "small"
    gru: bool = True
    dropout: float = 0.2
    dueling: bool = False

    def __post_init__(self) -> None:
        if self.arch not in ARCHS:
            raise ValueError(f"unknown network {self.arch!r} (known: {', '.join(ARCHS)})")
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError("dropout must be in [0, 1)")

    @property
    def hidden_size(self) -> int:
        return ARCHS[self.arch][2] if self.gru else 1

    def to_dict(self) -> dict:
        return {**asdict(self), "hidden_size": self.hidden_size}


class QNetwork(nn.Module):
    """``forward(frame uint8 (B,1,84,84), h_in float (B,H)) -> (q (B,81), h_out (B,H))``."""

    def __init__(self, config: NetConfig = NetConfig()) -> None:
        super().__init__()
        self.config = config
        convs, fc, hidden = ARCHS[config.arch]
        layers: list[nn.Module] = []
        c_in, side = 1, FRAME
        for c_out, k, s in convs:
            layers += [nn.Conv2d(c_in, c_out, k, s), nn.ReLU()]
            c_in, side = c_out, (side - k) // s + 1
        self.cnn = nn.Sequential(*layers, nn.Flatten(), nn.Linear(c_in * side * side, fc), nn.ReLU())
        self.gru = nn.GRU(fc, hidden, batch_first=True) if config.gru else None
        width = hidden if config.gru else fc
        self.dropout = nn.Dropout(config.dropout)
        self.head = nn.Linear(width, N_ACTIONS)
        self.value = nn.Linear(width, 1) if config.dueling else None

    @property
    def hidden_size(self) -> int:
        return self.config.hidden_size

    def initial_state(self, batch: int = 1, device=None) -> torch.Tensor:
        return torch.zeros(batch, self.hidden_size, device=device)

    def forward(self, frame: torch.Tensor, h_in: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = self.cnn(frame.to(torch.float32) * (1.0 / 255.0))
        if self.gru is not None:
            out, h = self.gru(x.unsqueeze(1), h_in.unsqueeze(0))
            x, h_out = out[:, 0], h[0]
        else:
            h_out = h_in * 0.0
        x = self.dropout(x)
        q = self.head(x)
        if self.value is not None:
            q = self.value(x) + q - q.mean(dim=1, keepdim=True)
        return q, h_out


def n_params(net: nn.Module) -> int:
    return sum(p.numel() for p in net.parameters())


def benchmark(config: NetConfig, repeats: int = 50, batch: int = 64) -> dict:
    """Parameter count, batch-1 forward ms and batch-``batch`` Double-DQN-shaped update ms (median and min of
    ``repeats``; one thread, CPU): what decides the env-step/update ratio a profile can afford."""
    torch.manual_seed(0)
    net, target = QNetwork(config), QNetwork(config)
    net.eval()
    frame1 = torch.randint(0, 256, (1, 1, FRAME, FRAME), dtype=torch.uint8)
    h1 = net.initial_state(1)
    fwd = []
    with torch.no_grad():
        for _ in range(repeats + 5):
            t = time.perf_counter()
            net(frame1, h1)
            fwd.append(time.perf_counter() - t)
    net.train()
    opt = torch.optim.Adam(net.parameters(), lr=1e-4)
    frames = torch.randint(0, 256, (batch, 1, FRAME, FRAME), dtype=torch.uint8)
    hs = torch.zeros(batch, net.hidden_size)
    act = torch.randint(0, N_ACTIONS, (batch,))
    upd = []
    for _ in range(max(5, repeats // 2) + 3):
        t = time.perf_counter()
        with torch.no_grad():
            q_next, _ = net(frames, hs)
            q_targ, _ = target(frames, hs)
            y = q_targ.gather(1, q_next.argmax(1, keepdim=True))[:, 0]
        q, _ = net(frames, hs)
        loss = nn.functional.smooth_l1_loss(q.gather(1, act[:, None])[:, 0], y)
        opt.zero_grad()
        loss.backward()
        nn.utils.clip_grad_norm_(net.parameters(), 10.0)
        opt.step()
        upd.append(time.perf_counter() - t)
    fwd, upd = sorted(fwd[5:]), sorted(upd[3:])
    return {"net": config.arch, "gru": config.gru, "dueling": config.dueling, "params": n_params(net),
            "forward_b1_ms": 1e3 * fwd[len(fwd) // 2], "forward_b1_min_ms": 1e3 * fwd[0],
            f"update_b{batch}_ms": 1e3 * upd[len(upd) // 2], f"update_b{batch}_min_ms": 1e3 * upd[0]}
