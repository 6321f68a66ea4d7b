"""Replay memory: every observation's uint8 frame stored once, n-step transitions assembled when sampled.

Layout: one slot per observation, in the order the agent saw them. A slot holds the frame, the 81-action validity
mask, the GRU state the agent had *when it acted there* (``h_in``; stored-state training, see ``export/dqn.py``),
the action taken (-1 for an episode's final observation, which has none), its reward, and whether the episode
ended after it (``end``; ``terminated`` when the end was a true terminal, so nothing is bootstrapped past it).
The successor of slot ``i`` is slot ``i + 1``; when an episode ends, its final observation gets a slot of its own.
So an n-step transition from ``i`` is slots ``i .. i + m`` (``m <= n``, cut at the episode's end) and no frame is
copied twice: 84 x 84 bytes per env step, 0.7 GB for 100 k steps.

Sampling picks slots uniformly (or by priority, ``prioritized=True``: proportional, ``alpha`` / ``beta`` as in
Schaul et al. 2016) among those with an action whose n-step successor is already written and not yet overwritten.
"""
from __future__ import annotations

import numpy as np

FRAME = 84


def nstep_return(rewards: np.ndarray, ends: np.ndarray, terminated: np.ndarray, gamma: float
                 ) -> tuple[float, int, bool]:
    """(discounted sum, steps m, bootstrap?) of one n-step window: the reference the vectorised sampler follows."""
    total, m = 0.0, len(rewards)
    for k, r in enumerate(rewards):
        total += gamma ** k * float(r)
        if ends[k]:
            return total, k + 1, not bool(terminated[k])
    return total, m, True


class Replay:
    def __init__(self, capacity: int, hidden_size: int, n_step: int = 1, gamma: float = 0.99,
                 prioritized: bool = False, alpha: float = 0.6, beta: float = 0.4) -> None:
        if capacity < n_step + 2:
            raise ValueError("replay capacity must exceed n_step + 1")
        self.capacity, self.n_step, self.gamma = int(capacity), int(n_step), float(gamma)
        self.frames = np.zeros((capacity, FRAME, FRAME), np.uint8)
        self.masks = np.zeros((capacity, 81), bool)
        self.h = np.zeros((capacity, hidden_size), np.float32)
        self.action = np.full(capacity, -1, np.int16)
        self.reward = np.zeros(capacity, np.float32)
        self.end = np.zeros(capacity, bool)
        self.terminated = np.zeros(capacity, bool)
        self.prioritized, self.alpha, self.beta = prioritized, alpha, beta
        self.priority = np.zeros(capacity, np.float64) if prioritized else None
        self._max_priority = 1.0
        self.head = 0                      # logical index of the next slot to write

    def __len__(self) -> int:
        return min(self.head, self.capacity)

    @property
    def full(self) -> bool:
        return self.head >= self.capacity

    def _write(self, frame, mask, h, action, reward, end, terminated) -> None:
        i = self.head % self.capacity
        self.frames[i] = np.asarray(frame, np.uint8).reshape(FRAME, FRAME)
        self.masks[i] = np.asarray(mask).astype(bool)
        self.h[i] = np.asarray(h, np.float32).reshape(-1)
        self.action[i], self.reward[i], self.end[i], self.terminated[i] = action, reward, end, terminated
        if self.priority is not None:
            self.priority[i] = self._max_priority if action >= 0 else 0.0
        self.head += 1

    def add(self, frame, mask, h, action: int, reward: float, terminated: bool, truncated: bool,
            next_frame=None, next_mask=None, next_h=None) -> None:
        """One env step from the observation (frame, mask) with state h. When the episode ends here, the final
        observation (next_*) is written too; otherwise the next ``add`` supplies it as its own observation."""
        end = bool(terminated or truncated)
        self._write(frame, mask, h, int(action), float(reward), end, bool(terminated))
        if end:
            self._write(next_frame, next_mask, next_h, -1, 0.0, False, False)

    def cut(self, next_frame, next_mask, next_h) -> None:
        """End the current episode here without a terminal (a demo budget ran out): bootstraps from next_*."""
        if self.head == 0:
            return
        last = (self.head - 1) % self.capacity
        if self.action[last] < 0 or self.end[last]:
            return
        self.end[last] = True
        self._write(next_frame, next_mask, next_h, -1, 0.0, False, False)

    # ------------------------------------------------------------------ sampling
    def _windows(self, logical: np.ndarray):
        """For starts ``logical``: ok flag, n-step return, steps m, bootstrap flag (vectorised nstep_return)."""
        n = self.n_step
        idx = (logical[:, None] + np.arange(n)[None, :]) % self.capacity          # (B, n)
        ok = self.action[logical % self.capacity] >= 0
        ends, term, rew = self.end[idx], self.terminated[idx], self.reward[idx].astype(np.float64)
        ended = np.cumsum(ends, axis=1) - ends                                   # ends strictly before k
        before = ended == 0                                                       # reward k is counted
        first_end = np.where(ends.any(axis=1), ends.argmax(axis=1), n - 1)
        m = np.where(ends.any(axis=1), first_end + 1, n)
        disc = self.gamma ** np.arange(n)[None, :]
        ret = (rew * disc * before).sum(axis=1)
        boot = ~(ends.any(axis=1) & term[np.arange(len(logical)), first_end])
        ok &= logical + m <= self.head - 1                                        # successor written
        ok &= logical >= self.head - len(self)                                   # not overwritten
        return ok, ret, m, boot

    def sample(self, batch: int, rng: np.random.Generator) -> dict:
        if len(self) < self.n_step + 2:
            raise ValueError("replay holds too few observations to sample")
        lo = self.head - len(self)
        picked: list[np.ndarray] = []
        got = 0
        for _ in range(64):
            if self.prioritized:
                p = self.priority[: len(self)] ** self.alpha
                phys = rng.choice(len(self), size=2 * batch, p=p / p.sum())
                logical = lo + (phys - lo) % self.capacity
            else:
                logical = rng.integers(lo, self.head, size=2 * batch)
            ok = self._windows(logical)[0]
            picked.append(logical[ok])
            got += int(ok.sum())
            if got >= batch:
                break
        logical = np.concatenate(picked)[:batch]
        if len(logical) < batch:
            raise ValueError("replay has too few complete transitions to sample")
        ok, ret, m, boot = self._windows(logical)
        cur = logical % self.capacity
        nxt = (logical + m) % self.capacity
        weights = np.ones(batch, np.float32)
        if self.prioritized:
            p = self.priority[: len(self)] ** self.alpha
            prob = p[cur] / p.sum()
            w = (len(self) * prob) ** (-self.beta)
            weights = (w / w.max()).astype(np.float32)
        return {"frame": self.frames[cur][:, None], "mask": self.masks[cur], "h": self.h[cur],
                "action": self.action[cur].astype(np.int64), "ret": ret.astype(np.float32),
                "discount": (self.gamma ** m * boot).astype(np.float32),
                "next_frame": self.frames[nxt][:, None], "next_mask": self.masks[nxt], "next_h": self.h[nxt],
                "weights": weights, "slots": cur}

    def update_priorities(self, slots: np.ndarray, td_abs: np.ndarray, eps: float = 1e-3) -> None:
        if self.priority is None:
            return
        p = np.abs(td_abs) + eps
        self.priority[slots] = p
        self._max_priority = max(self._max_priority, float(p.max()))

    # ------------------------------------------------------------------ persistence (demos only)
    def state(self) -> dict:
        n = len(self)
        order = (np.arange(self.head - n, self.head)) % self.capacity
        return {"frames": self.frames[order], "masks": self.masks[order], "h": self.h[order],
                "action": self.action[order], "reward": self.reward[order], "end": self.end[order],
                "terminated": self.terminated[order]}

    def load(self, state: dict) -> None:
        n = len(state["action"])
        if n > self.capacity:
            raise ValueError("saved replay larger than this one")
        for name in ("frames", "masks", "h", "action", "reward", "end", "terminated"):
            getattr(self, name)[:n] = state[name]
        self.head = n
        if self.priority is not None:
            self.priority[:n] = np.where(self.action[:n] >= 0, 1.0, 0.0)
