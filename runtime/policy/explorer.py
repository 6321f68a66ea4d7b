"""The learned explorers (Yan et al. 2023): a DQN picks the next goal among 81 actions from the 84 x 84 local map,
the frontier rescue (``runtime.explore.frontier``) covers for it.

A decision: build the observation from the snapshot, run the ONNX model (the GRU state advances), rank the 81
actions by Q, take the best *valid* one (``validity.action_validity``: in the grid, far enough, free, outside the
inflation, reachable, informative), pass it through the shared ``GoalAdapter`` and return ``Goal(source="dqn")``.

- ``hybrid`` (the paper's method) asks the rescue instead (``FrontierExplorer.decide``: its blacklist, visited
  memory and ``no_frontier`` / ``all_blacklisted`` ends) when no action is valid (``no_valid_action``; or
  ``low_gain`` when reachable goals exist but none sees ``min_info_gain_m2`` of unknown), right after a DQN goal
  failed (``failed``), or when the best valid action lies within ``repeat_radius_m`` of a failed goal
  (``repeat``). A model that cannot be loaded makes it frontier-only (``no_model``), with one ``model_refused``
  event (``take_events``).
- ``dqn`` asks the rescue only when no action is usable at all: it skips actions that repeat a failed goal and
  takes the next best. A model that cannot be loaded is refused at construction (``ModelRefused``).
- ``hybrid-untrained``: ``hybrid`` with the untrained model (same network, random weights): the ablation that
  shows what the training adds.

The GRU state is zeroed when the explorer is made (one explorer per run) and advances on every decision, whoever's
goal is used, so the network sees the sequence of decision-time maps as in training. Between decisions the current
goal is kept (``frontier.replan_period_s``, re-checked when the autonomy asks, at once after a report) while it is
still safe and reachable and still informative: its information gain stays at least
``min(min_info_gain_m2, half its gain when chosen)``. A DQN asked every second changes its mind every second; the
robot would oscillate between goals and reach none. The network is not run for a kept goal.

Termination: ``frontier.ends_on`` (coverage / stuck / budget, the shared monitor) and Done when the rescue says
Done and no DQN action is usable. Counters ``dqn_goals`` / ``rescues`` (goals from each source) and
``rescue_reasons`` are for summary.json; ``last`` holds the Q-values (``costs = -q``, ``extra["q"]``) and each
action's validity reason (``skipped``). No clock is read here: the autonomy times each decision.
"""
from __future__ import annotations

import dataclasses
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..explore.base import Considered, check_outcome
from ..explore.blacklist import RadiusBlacklist
from ..explore.config import ExploreConfig
from ..explore.frontier import FrontierExplorer
from ..explore.goal_adapter import GoalAdapter
from ..explore.termination import TerminationMonitor
from ..mapping.snapshot import MapSnapshot
from ..messages import Done, Event, Goal, Severity
from .actions import action_table
from .model_meta import ModelRefused
from .observation import ObservationBuilder, ObservationSpec
from .session import DEFAULT_MODEL, UNTRAINED_MODEL, PolicySession, model_file
from .validity import LOW_GAIN, Validity, action_validity, info_gain, keep_level_m2

DQN, RESCUE = "dqn", "rescue"


@dataclass(frozen=True)
class DqnChoice:
    q: np.ndarray | None               # (81,) Q-values; None without a model
    validity: Validity
    skipped: tuple[str, ...]           # per action: its validity reason, "repeat" / "rejected", or "" (usable)
    index: int                         # the best usable action, -1 if none
    xy: tuple[float, float] | None     # its goal after the adapter
    repeat_best: bool                  # the best valid action lies within repeat_radius_m of a failed goal


class PolicyExplorer:
    def __init__(self, config: ExploreConfig | None = None, rng_seed: int = 0, *, name: str = "hybrid",
                 hybrid: bool = True, default_model: Path = DEFAULT_MODEL, force_model: bool = False) -> None:
        self.name = name
        self.hybrid = hybrid
        self.config = config or ExploreConfig()
        self.policy = self.config.policy
        self.spec = ObservationSpec(window_m=self.policy.window_m)
        self.table = action_table(self.policy.layout)
        self.builder = ObservationBuilder(self.spec)
        self.rescue = FrontierExplorer(self.config, rng_seed)
        self._adapter = GoalAdapter(self.config.adapter)
        self._monitor = TerminationMonitor(self.config.termination, self.config.frontier.ends_on)
        self.failed = RadiusBlacklist(self.policy.repeat_radius_m)
        path = default_model if force_model else model_file(self.policy, default_model)
        self.session: PolicySession | None = None
        self.refused: str | None = None
        try:
            self.session = PolicySession(path, self.policy, self.spec, self.table)
        except ModelRefused as exc:
            if not hybrid:
                raise
            self.refused = str(exc)
        self.model_path: str | None = str(path) if self.session is not None else None
        self._events: list[Event] = []
        self._told_refusal = False
        self._current: Goal | None = None
        self._keep_gain = 0.0
        self._last_plan_s: float | None = None
        self._plan_now = True
        self._failed_last = False
        self._done: Done | None = None
        self.last: Considered | None = None
        self.dqn_goals = 0
        self.rescues = 0
        self.rescue_reasons: Counter[str] = Counter()

    @property
    def current_goal(self) -> Goal | None:
        return self._current

    def reset(self) -> None:
        """Zero the GRU state (a new run; the constructor already starts from zero)."""
        if self.session is not None:
            self.session.reset()

    def take_events(self) -> list[Event]:
        out, self._events = self._events, []
        return out

    # ------------------------------------------------------------------ the stage
    def step(self, snapshot: MapSnapshot, now_s: float, travelled_m: float) -> Goal | Done | None:
        if self.refused is not None and not self._told_refusal:
            self._told_refusal = True
            self._events.append(Event(now_s, self.name, "model_refused", f"frontier-only: {self.refused}",
                                      Severity.WARNING))
        if self._done is not None:
            return self._done
        fired = self._monitor.check(snapshot, now_s, travelled_m)
        if fired is not None:
            return self._finish(now_s, *fired)
        due = (self._plan_now or self._current is None or self._last_plan_s is None
               or now_s - self._last_plan_s >= self.config.frontier.replan_period_s)
        if not due:
            return None
        self._last_plan_s = now_s
        dropped = ""
        if not self._plan_now and self._current is not None:
            dropped = self._drop_reason(snapshot)
            if not dropped:
                self.last = Considered(stamp_s=now_s, status="keep", extra={"source": self._current.source})
                return None
        self._plan_now = False
        result = self.decide(snapshot, now_s)
        if dropped and self.last is not None:
            self.last.extra["dropped"] = dropped       # why the previous goal went: "unsafe" | "explored"
        return result

    def report(self, goal: Goal, outcome: str) -> None:
        check_outcome(outcome)
        if outcome == "failed":
            self.failed.add(goal.x_m, goal.y_m)
            if goal.source == DQN:
                self._failed_last = True
        self.rescue.report(goal, outcome)          # its blacklist / visited memory covers the DQN's goals too
        if self._current is not None and _same_place(goal, self._current):
            self._current = None                   # by place, not identity: the autonomy keeps its own copy of a
            self._plan_now = True                  # goal re-issued at the same point (its _same_goal, 1 cm)

    # ------------------------------------------------------------------ one decision
    def decide(self, snapshot: MapSnapshot, now_s: float) -> Goal | Done | None:
        """A decision now (no keeping): the GRU advances, then the DQN's goal or the rescue's."""
        if self._done is not None:
            return self._done
        choice = self.dqn_choice(snapshot)
        q, validity, mask = choice.q, choice.validity, choice.validity.mask
        view = {"stamp_s": now_s, "candidates_xy_m": validity.goals_xy_m, "skipped": choice.skipped,
                "costs": -q.astype(np.float64) if q is not None else np.zeros(len(mask)),
                "extra": {"q": q, "gain_m2": validity.gain_m2, "model": self.model_path, "refused": self.refused}}
        pick, pick_xy = choice.index, choice.xy
        why = None
        if q is None:
            why = "no_model"
        elif not mask.any():
            why = "low_gain" if np.any(validity.reason == LOW_GAIN) else "no_valid_action"
        elif self.hybrid and self._failed_last:
            why = "failed"
        elif self.hybrid and choice.repeat_best:
            why = "repeat"
        elif pick < 0:
            why = "no_valid_action"
        rescued = None
        if why is not None:
            rescued = self.rescue.decide(snapshot, now_s)
            view["extra"]["rescue_why"] = why
            view["extra"]["rescue"] = self.rescue.last
        if isinstance(rescued, Goal):
            self.rescue_reasons[why] += 1
            return self._set(snapshot, dataclasses.replace(rescued, source=RESCUE), view, "goal")
        if pick >= 0:                              # the DQN's goal (or the rescue had nothing to offer)
            goal = Goal(stamp_s=now_s, x_m=pick_xy[0], y_m=pick_xy[1], source=DQN,
                        info_gain=float(validity.gain_m2[pick]))
            view["chosen"] = pick
            return self._set(snapshot, goal, view, "goal")
        if isinstance(rescued, Done):
            return self._finish(now_s, rescued.reason, rescued.detail, view)
        self.last = Considered(status="wait", **view)
        return None

    def dqn_choice(self, snapshot: MapSnapshot) -> DqnChoice:
        """Observation -> ONNX (the GRU advances) -> validity -> the best usable action through the adapter: the
        DQN's side of a decision (what ``hexplore bench latency`` times as ``decision_ms``)."""
        q = None
        if self.session is not None:
            q, _ = self.session.run(self.builder.from_snapshot(snapshot))
        validity = action_validity(snapshot, self.table, self.policy)
        skipped = np.array(validity.reasons(), dtype=object)
        mask = validity.mask
        pick, pick_xy, repeat_best = -1, None, False
        if q is not None and mask.any():
            repeat = mask & self.failed.mask(validity.goals_xy_m)
            skipped[repeat] = "repeat"
            order = np.argsort(-q, kind="stable")
            repeat_best = bool(repeat[next(int(k) for k in order if mask[k])])
            for k in order:
                if skipped[k]:
                    continue
                xy = self._adapter.snap(snapshot, *validity.goals_xy_m[k])
                if xy is None:
                    skipped[k] = "rejected"
                    continue
                pick, pick_xy = int(k), xy
                break
        return DqnChoice(q, validity, tuple(skipped), pick, pick_xy, repeat_best)

    # ------------------------------------------------------------------ internals
    def _set(self, snapshot: MapSnapshot, goal: Goal, view: dict, status: str) -> Goal:
        self._current = goal
        self._failed_last = False
        gain = float(info_gain(snapshot, np.array([[goal.x_m, goal.y_m]]), self.policy)[0])
        self._keep_gain = keep_level_m2(gain, self.policy)
        view["extra"]["source"] = goal.source
        self.last = Considered(status=status, **view)
        if goal.source == DQN:
            self.dqn_goals += 1
        else:
            self.rescues += 1
        return goal

    def _drop_reason(self, snapshot: MapSnapshot) -> str:
        """Why the current goal must go ("" = keep it): no longer safe and reachable, or no longer informative."""
        cur = self._current
        if not self._adapter.is_safe(snapshot, cur.x_m, cur.y_m):
            return "unsafe"
        gain = float(info_gain(snapshot, np.array([[cur.x_m, cur.y_m]]), self.policy)[0])
        return "explored" if gain < self._keep_gain else ""

    def _finish(self, now_s: float, reason: str, detail: str, view: dict | None = None) -> Done:
        self._done = Done(stamp_s=now_s, reason=reason, detail=detail)
        view = dict(view or {"stamp_s": now_s})
        self.last = Considered(status=f"done:{reason}", **view)
        return self._done


def _same_place(a: Goal, b: Goal) -> bool:
    return abs(a.x_m - b.x_m) < 0.01 and abs(a.y_m - b.y_m) < 0.01


def dqn(config: ExploreConfig | None = None, rng_seed: int = 0) -> PolicyExplorer:
    """The DQN alone (rescue only when no action is usable); refuses a model it cannot use."""
    return PolicyExplorer(config, rng_seed, name="dqn", hybrid=False)


def hybrid(config: ExploreConfig | None = None, rng_seed: int = 0) -> PolicyExplorer:
    """The paper's method: DQN goals with frontier rescue; frontier-only (with an event) without a usable model."""
    return PolicyExplorer(config, rng_seed, name="hybrid", hybrid=True)


def hybrid_untrained(config: ExploreConfig | None = None, rng_seed: int = 0) -> PolicyExplorer:
    """``hybrid`` with the untrained model file (``runtime/models/hexplore_untrained.onnx``), whatever
    ``policy.model_path`` says: the ablation of the training itself."""
    return PolicyExplorer(config, rng_seed, name="hybrid-untrained", hybrid=True, default_model=UNTRAINED_MODEL,
                          force_model=True)
