"""``hexplore replay``: captures drive the same ``Runtime`` on the captures' own time, as fast as the CPU allows.

A ``SimClock`` steps the runtime every ``tick_s`` of capture time (integer microseconds, see replay_inputs); before
each step the VLP-16 payloads stamped at or before now go into a ``QueueSource`` and the received CAN frames (R)
into a ``ReplayBus``, which records what the driver sends (``sent.log``) instead of sending it. Without a CAN log
(or with ``[replay] stationary = true``) a stationary base is synthesised. One thread, no wall clock in anything
written except ``timing.json``: the same inputs give the same ``map.yaml``, ``map.png``, ``sent.log``,
``events.jsonl`` and ``summary.json``, bit for bit.
"""
from __future__ import annotations

import dataclasses
import inspect
import json
import math
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from drivers.vlp16.packets import DATA_PORT, POSITION_PORT
from drivers.vlp16.sources import QueueSource

from .app import Runtime
from .clock import SimClock
from .config import ConfigError, from_dict
from .mapping.grid_io import save_grid
from .mapping.mapio import FREE, OCCUPIED, UNKNOWN
from .messages import Event, Severity
from .recording import event_json, sha256_of
from .replay_bus import ReplayBus
from .replay_inputs import (US, CanStats, LidarStats, Lookahead, ReplayInputError, StationaryBase, can_stream,
                            check_readable, first_stamp_can, first_stamp_pcap, lidar_stream)
from .settings import Settings, load_settings, settings_from_dict

OUTPUTS = ("map.yaml", "map.png", "sent.log", "events.jsonl", "summary.json")    # deterministic; timing.json is not
SOURCE = "replay"
# events whose existence depends on the host's speed (a decision that took longer than its budget): counted in
# timing.json, kept out of events.jsonl, or two replays of the same inputs would differ
WALL_CLOCK_KINDS = frozenset({"budget_overrun"})


@dataclass(frozen=True)
class ReplayConfig:
    """The ``[replay]`` table (configs/replay.toml)."""
    explorer: str = "frontier"     # the explorer when the recording names none (a recording's own one is pinned)
    tick_s: float = 0.01           # the runtime is stepped every tick of capture time
    stationary: bool = False       # true: ignore any CAN log and synthesise a base standing at the origin
    max_s: float = 0.0             # stop after this much capture time; 0 = at the end of the inputs
    autostart: bool = True         # the supervisor arms and explores at once (an operator's start is not recorded)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.tick_s) and 1e-4 <= self.tick_s <= 0.1):
            raise ValueError(f"tick_s must be in [0.0001, 0.1] (got {self.tick_s})")
        if not (math.isfinite(self.max_s) and self.max_s >= 0):
            raise ValueError(f"max_s must be >= 0 (got {self.max_s})")


@dataclass(frozen=True)
class ReplayPlan:
    """Everything a replay needs, resolved: which files, which settings, which explorer and model."""
    pcaps: tuple[Path, ...]
    logs: tuple[Path, ...]
    settings: Settings
    replay: ReplayConfig
    explorer: str
    seed: int = 0
    origin_s: float = 0.0          # capture stamp of replay time 0
    recorded_explorer: str | None = None
    model_sha256: str | None = None     # of the model the explorer will load (None: it loads none)
    recorded_model_sha256: str | None = None


def _numbered(paths: list[Path]) -> list[Path]:
    def key(p: Path) -> tuple[int, str]:
        digits = p.stem.rsplit("-", 1)[-1]
        return (int(digits) if digits.isdigit() else -1, p.name)
    return sorted(paths, key=key)


def load_config(path: str | Path | None) -> tuple[Settings, ReplayConfig]:
    """A TOML config's runtime tables plus its ``[replay]`` table."""
    settings, foreign = load_settings(path, foreign=("replay",))
    try:
        return settings, from_dict(ReplayConfig, foreign.get("replay", {}), "replay")
    except ConfigError as exc:
        raise ConfigError(f"{Path(path).name}: {exc}") from None


def plan_recording(directory: str | Path, config: str | Path | None = None) -> ReplayPlan:
    """A recording folder: ``hexplore sim --record`` (lidar.pcap, can.log, meta.json with the config) or
    ``hexplore run --record`` (lidar-NNNN.pcap, can-NNNN.log, meta.json, config.json)."""
    d = Path(directory)
    if not d.is_dir():
        raise ReplayInputError(f"{d}: no such recording folder")
    meta_path = d / "meta.json"
    try:
        meta = json.loads(meta_path.read_text())
    except FileNotFoundError:
        raise ReplayInputError(f"{d}: no meta.json (not a recording; use --pcap for a bare capture)") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ReplayInputError(f"{meta_path}: not a readable recording meta.json ({type(exc).__name__})") from None
    if not isinstance(meta, dict):
        raise ReplayInputError(f"{meta_path}: expected a JSON object")
    pcaps = _numbered(list(d.glob("lidar-*.pcap"))) or ([d / "lidar.pcap"] if (d / "lidar.pcap").exists() else [])
    logs = _numbered(list(d.glob("can-*.log"))) or ([d / "can.log"] if (d / "can.log").exists() else [])
    if not pcaps:
        raise ReplayInputError(f"{d}: no lidar capture (lidar.pcap or lidar-NNNN.pcap)")
    if config is not None:
        settings, replay = load_config(config)
    else:
        replay = ReplayConfig()
        table = _recorded_settings(d, meta)
        try:
            settings = settings_from_dict(table) if table is not None else Settings()
        except ConfigError as exc:
            raise ReplayInputError(f"{d}: recorded config: {exc}") from None
    explorer = meta.get("explorer") if isinstance(meta.get("explorer"), str) and meta.get("explorer") else None
    epoch = meta.get("epoch_s")
    origin = float(epoch) if isinstance(epoch, (int, float)) and math.isfinite(epoch) else None
    return _finish(pcaps, logs, settings, replay, explorer or replay.explorer, int(meta.get("seed") or 0), origin,
                   explorer, meta.get("model_sha256"))


def _recorded_settings(d: Path, meta: dict) -> dict | None:
    cfg = d / "config.json"
    if cfg.exists():
        try:
            data = json.loads(cfg.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise ReplayInputError(f"{cfg}: not readable JSON ({type(exc).__name__})") from None
        return data if isinstance(data, dict) else None
    table = (meta.get("config") or {}).get("runtime") if isinstance(meta.get("config"), dict) else None
    return table if isinstance(table, dict) else None


def plan_files(pcap: str | Path, can_log: str | Path | None = None, config: str | Path | None = None) -> ReplayPlan:
    """A bare capture (and optionally a CAN log): the config's settings and ``[replay]`` table, else defaults."""
    settings, replay = load_config(config)
    pcaps, logs = [Path(pcap)], [Path(can_log)] if can_log is not None else []
    return _finish(pcaps, logs, settings, replay, replay.explorer, 0, None, None, None)


def _with_autostart(settings: Settings, on: bool) -> Settings:
    safety = getattr(settings, "safety", None)
    if not on or safety is None or getattr(safety, "autostart", True):
        return settings
    return dataclasses.replace(settings, safety=dataclasses.replace(safety, autostart=True))


def _finish(pcaps, logs, settings, replay, explorer, seed, origin, recorded_explorer, recorded_sha) -> ReplayPlan:
    settings = _with_autostart(settings, replay.autostart)
    for p in (*pcaps, *logs):
        if not p.exists():
            raise ReplayInputError(f"{p}: no such file")
        if p.is_dir():
            raise ReplayInputError(f"{p}: is a directory")
    check_readable(pcaps, logs)
    if first_stamp_pcap(pcaps, (settings.lidar.data_port,)) is None and \
            first_stamp_pcap(pcaps, (DATA_PORT,)) is not None:
        # `hexplore run --record` writes the sensor's own ports (2368/8308) whatever port the run listened on
        settings = dataclasses.replace(settings, lidar=dataclasses.replace(
            settings.lidar, data_port=DATA_PORT, position_port=POSITION_PORT))
    if first_stamp_pcap(pcaps, (settings.lidar.data_port,)) is None:
        raise ReplayInputError(f"{pcaps[0]}: no VLP-16 data packets (UDP port {settings.lidar.data_port})"
                               + (f" in any of {len(pcaps)} files" if len(pcaps) > 1 else ""))
    if replay.stationary:
        logs = []
    if origin is None:
        stamps = [s for s in (first_stamp_pcap(pcaps), first_stamp_can(logs)) if s is not None]
        origin = min(stamps) if stamps else 0.0
    return ReplayPlan(tuple(pcaps), tuple(logs), settings, replay, explorer, seed, origin, recorded_explorer,
                      None, recorded_sha if isinstance(recorded_sha, str) else None)


def pin_model(plan: ReplayPlan, model: str | Path | None, allow_change: bool) -> ReplayPlan:
    """``--model FILE`` (else the recording's model): refused when its sha256 is not the recording's, unless
    ``allow_change``. A recording without a model hash pins nothing; the hash used is reported either way."""
    from .policy.session import model_file
    settings = plan.settings
    if model is not None:
        policy = dataclasses.replace(settings.explore.policy, model_path=str(Path(model).resolve()))
        settings = dataclasses.replace(settings, explore=dataclasses.replace(settings.explore, policy=policy))
    path = model_file(settings.explore.policy)
    sha = None
    if path.is_file():
        sha = sha256_of(path)
    elif model is not None:
        raise ReplayInputError(f"{model}: no such model file")
    pinned = plan.recorded_model_sha256
    if pinned and sha != pinned and not allow_change:
        raise ReplayInputError(f"model {path} has sha256 {sha or '(missing)'}, the recording's was {pinned} "
                               "(--allow-model-change to replay with it anyway)")
    return dataclasses.replace(plan, settings=settings, model_sha256=sha)


class EventTap:
    """New runtime events after each step. Uses ``Runtime(event_sink=...)`` where the runtime takes one, else
    reads the growing ``runtime.events`` list from where it left off."""

    def __init__(self) -> None:
        self._buffer: list[Event] = []
        self._seen = 0
        self.sink = "event_sink" in inspect.signature(Runtime.__init__).parameters

    def runtime_kwargs(self) -> dict:
        return {"event_sink": self._buffer.append} if self.sink else {}

    def take(self, runtime: Runtime) -> list[Event]:
        if self.sink:
            out, self._buffer = self._buffer, []
            return out
        events = runtime.events
        out = events[self._seen:]
        self._seen = len(events)
        return out


def run_replay(plan: ReplayPlan, out_dir: str | Path) -> dict:
    """Replay ``plan`` and write the outputs into ``out_dir``; returns summary.json's content."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    wall0 = time.perf_counter()              # timing.json only; nothing the replay decides reads it
    tick_us = int(round(plan.replay.tick_s * US))
    max_us = int(round(plan.replay.max_s * US)) if plan.replay.max_s > 0 else None
    lidar_stats, can_stats = LidarStats(), CanStats(synthetic=not plan.logs)
    ports = (plan.settings.lidar.data_port, plan.settings.lidar.position_port)
    lidar = Lookahead(lidar_stream(list(plan.pcaps), plan.origin_s, ports, lidar_stats))
    frames = Lookahead(can_stream(list(plan.logs), plan.origin_s, can_stats))
    firsts = [t for t in (lidar.next_us, frames.next_us) if t is not None]
    k = max(0, math.floor(min(firsts) / tick_us)) if firsts else 0
    start_s = k * tick_us / US
    clock = SimClock(start_s)
    base = StationaryBase((k + 1) * tick_us) if can_stats.synthetic else None
    queue = QueueSource(max_packets=1 << 30)
    tap = EventTap()
    events_counts: Counter[str] = Counter()
    wall_clock_events: Counter[str] = Counter()
    termination = "end_of_input"
    with open(out / "sent.log", "w", encoding="ascii", newline="\n") as sent_fh, \
            open(out / "events.jsonl", "w", encoding="utf-8", newline="\n") as ev_fh:
        def write_events(evs: list[Event]) -> None:
            for e in evs:
                if e.kind in WALL_CLOCK_KINDS:
                    wall_clock_events[e.kind] += 1
                    continue
                events_counts[e.kind] += 1
                ev_fh.write(event_json(e))

        bus = ReplayBus(clock.now, sent_fh.write, epoch_s=plan.origin_s)
        runtime = Runtime(plan.settings, bus, plan.explorer, packets=queue, seed=plan.seed, **tap.runtime_kwargs())
        ticks = 0
        while True:
            if lidar.exhausted and frames.exhausted and ticks:
                break
            k += 1
            now_us = k * tick_us
            if max_us is not None and now_us > max_us:
                termination = "max_s"
                break
            now = now_us / US
            clock.set(now)
            for t, payload, port in lidar.until(now_us):
                queue.push(payload, t / US, port)
            due = [m for _, m in frames.until(now_us)]
            if base is not None:
                due += base.frames_until(now_us)
            bus.deliver(due)
            runtime.step(now)
            ticks += 1
            write_events(tap.take(runtime))
        end_s = clock.now()
        runtime.shutdown(end_s)
        write_events(tap.take(runtime))
        write_events(_input_events(end_s, lidar_stats, can_stats))
        bus.shutdown()
    if runtime.done is not None:
        termination = f"done:{runtime.done.reason}"
    grid = runtime.autonomy.map.grid
    tri, geometry = grid.tri, grid.geometry
    save_grid(out / "map.yaml", tri, geometry, image_name="map.png", extra={"frame": "odom"})
    summary = _summary(plan, runtime, bus, lidar_stats, can_stats, events_counts, ticks, start_s, end_s,
                       termination, tri)
    (out / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    wall_s = time.perf_counter() - wall0
    timing = {"wall_s": round(wall_s, 3), "replayed_s": summary["replayed_s"],
              "speed_x_realtime": round(summary["replayed_s"] / wall_s, 2) if wall_s > 0 else None,
              "wall_clock_events": dict(sorted(wall_clock_events.items())), "stage_times": runtime.times.table()}
    (out / "timing.json").write_text(json.dumps(timing, indent=1) + "\n")
    return summary


def _input_events(now: float, lidar: LidarStats, can_: CanStats) -> list[Event]:
    out = []
    for name in lidar.truncated_files:
        out.append(Event(now, SOURCE, "input_truncated", f"{name}: the capture ends inside a record (tail skipped)"))
    for name in lidar.corrupt_files:
        out.append(Event(now, SOURCE, "input_corrupt", f"{name}: an impossible record header; the rest skipped"))
    for name in lidar.unreadable_files:
        out.append(Event(now, SOURCE, "input_unreadable", f"{name}: could not be read", Severity.ERROR))
    if can_.bad_lines:
        out.append(Event(now, SOURCE, "input_bad_lines", f"{can_.bad_lines} CAN log lines skipped: "
                         + "; ".join(can_.bad_line_list[:5])))
    if lidar.out_of_order or can_.out_of_order:
        out.append(Event(now, SOURCE, "input_out_of_order", f"stamps going backwards: lidar {lidar.out_of_order}, "
                         f"can {can_.out_of_order} (delivered at once)"))
    return out


def _summary(plan: ReplayPlan, runtime: Runtime, bus: ReplayBus, lidar: LidarStats, can_: CanStats,
             events: Counter, ticks: int, start_s: float, end_s: float, termination: str, tri: np.ndarray
             ) -> dict:
    autonomy = runtime.autonomy
    explorer_model = getattr(autonomy.explorer, "model_path", None)
    front = getattr(runtime, "front", None) or getattr(getattr(runtime, "lidar", None), "front", None)
    decoder = front.decoder.stats if front is not None else Counter()
    decode_errors = {k: int(v) for k, v in sorted(decoder.items())
                     if k.startswith(("packet_", "block_")) and v}
    return {
        "explorer": plan.explorer,
        "recorded_explorer": plan.recorded_explorer,
        "seed": plan.seed,
        "model_sha256": plan.model_sha256 if explorer_model else None,
        "recorded_model_sha256": plan.recorded_model_sha256,
        "origin_s": plan.origin_s,
        "tick_s": plan.replay.tick_s,
        "ticks": ticks,
        "start_s": round(start_s, 6),
        "end_s": round(end_s, 6),
        "replayed_s": round(end_s - start_s, 6),
        "termination": termination,
        "inputs": {
            "lidar": {"files": lidar.files, "data_packets": lidar.data_packets,
                      "position_packets": lidar.position_packets, "other_port": lidar.other_port,
                      "truncated_files": lidar.truncated_files, "corrupt_files": lidar.corrupt_files,
                      "unreadable_files": lidar.unreadable_files, "skipped": dict(sorted(lidar.skipped.items())),
                      "out_of_order": lidar.out_of_order},
            "can": {"files": can_.files, "frames_rx": can_.frames_rx, "frames_tx_recorded": can_.frames_tx_recorded,
                    "bad_lines": can_.bad_lines, "bad_line_list": can_.bad_line_list,
                    "out_of_order": can_.out_of_order, "synthetic_base": can_.synthetic},
        },
        "decode_errors": decode_errors,
        "revolutions": int(runtime.revolutions),
        "frames_delivered": bus.delivered,
        "frames_sent": bus.sent,
        "frames_sent_by_id": {f"0x{k:03X}": v for k, v in sorted(bus.sent_by_id.items())},
        "map": {"width": int(tri.shape[1]), "height": int(tri.shape[0]), "occupied": int((tri == OCCUPIED).sum()),
                "free": int((tri == FREE).sum()), "unknown": int((tri == UNKNOWN).sum())},
        "goal_outcomes": dict(sorted(autonomy.outcomes.items())),
        "travelled_odometry_m": round(float(autonomy.travelled_m), 4),
        "events": dict(sorted(events.items())),
    }
