"""`hexplore bench can`: command -> feedback latency over python-can's udp_multicast (hop_limit 0, this host only).

A responder child process plays a base that answers at once: every 0x111 it receives is decoded (cantools) and its
velocities sent back as 0x221. The bench sends one 0x111 at a time (a unique velocity pair as the sequence number)
and times until the matching 0x221 is decoded. Interleaved with it, a raw echo on spare ids (no codec) is the peer
that shows what the transport alone costs, under the same load. Bounded: ``--frames`` each (default 2,000).
"""
from __future__ import annotations

import os
import random
import select
import subprocess
import sys
import time
from typing import TYPE_CHECKING

from drivers.scout.config import DEFAULT_UDP_GROUP, BusConfig
from runtime.cli import CliError, json_dumps, non_negative_int, port_or_zero, positive_int

if TYPE_CHECKING:                 # python-can and cantools load when the bench runs, not at registration
    import can

RAW_REQUEST, RAW_REPLY = 0x7F0, 0x7F1
REPLY_TIMEOUT_S = 0.5


def register(commands) -> None:
    p = commands.command("bench", "can", "CAN command->feedback latency over udp_multicast (hop_limit 0)", _bench,
                         group_help="benchmarks (each prints its figures)")
    p.add_argument("--frames", type=positive_int, default=2000,
                   help="measured round trips per variant (default 2000, at least 10)")
    p.add_argument("--warmup", type=non_negative_int, default=100)
    p.add_argument("--port", type=port_or_zero, default=0,
                   help="udp_multicast port (default: a random free-looking one)")
    p.add_argument("--json", metavar="FILE", help="also write the figures as JSON")


def _bus(port: int) -> "can.BusABC":
    from drivers.scout.bus import open_bus
    return open_bus(BusConfig(interface="udp_multicast", channel=DEFAULT_UDP_GROUP, port=port, hop_limit=0))


def _seq_values(seq: int) -> tuple[float, float]:
    """A unique (v, omega) per sequence number, exact on the 1 mm/s, 1 mrad/s grid."""
    return ((seq % 2001) - 1000) / 1000.0, ((seq // 2001) % 2001 - 1000) / 1000.0


def _percentile(sorted_us: list[float], q: float) -> float:
    return sorted_us[min(len(sorted_us) - 1, int(round(q * (len(sorted_us) - 1))))]


class _Client:
    def __init__(self, bus: "can.BusABC") -> None:
        from drivers.scout.codec import ScoutCodec
        self.bus = bus
        self.codec = ScoutCodec()

    def codec_round_trip(self, seq: int) -> float | None:
        from drivers.scout.codec import MOTION_STATE
        v, w = _seq_values(seq)
        t0 = time.perf_counter_ns()
        self.bus.send(self.codec.motion_command(v, w))
        return self._wait(t0, lambda m: m.arbitration_id == MOTION_STATE and self._matches(m, v, w))

    def raw_round_trip(self, seq: int) -> float | None:
        import can
        payload = seq.to_bytes(8, "big")
        t0 = time.perf_counter_ns()
        self.bus.send(can.Message(arbitration_id=RAW_REQUEST, data=payload, is_extended_id=False))
        return self._wait(t0, lambda m: m.arbitration_id == RAW_REPLY and bytes(m.data) == payload)

    def _matches(self, msg: "can.Message", v: float, w: float) -> bool:
        from drivers.scout.codec import Decoded
        r = self.codec.decode(msg)
        return (isinstance(r, Decoded) and abs(r.signals["linear_velocity_mps"] - v) < 5e-4
                and abs(r.signals["angular_velocity_radps"] - w) < 5e-4)

    def _wait(self, t0: int, match) -> float | None:
        deadline = t0 + int(REPLY_TIMEOUT_S * 1e9)
        while True:
            left = (deadline - time.perf_counter_ns()) / 1e9
            if left <= 0:
                return None
            msg = self.bus.recv(timeout=left)      # our own frames come back too: skip them
            if msg is not None and match(msg):
                return (time.perf_counter_ns() - t0) / 1000.0


def _start_responder(port: int, total: int) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "runtime.bench.can", "--responder", str(port), str(total)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    ready, _, _ = select.select([proc.stdout], [], [], 30.0)
    line = proc.stdout.readline() if ready else ""
    if line.strip() != "ready":
        proc.kill()
        err = proc.communicate(timeout=5)[1].strip().splitlines()
        raise CliError(f"bench responder did not start: {(err[-1] if err else line.strip()) or 'no output'}")
    return proc


def _bench(args) -> int:
    if args.frames < 10 or args.warmup < 0:
        raise CliError("--frames must be >= 10 and --warmup >= 0")
    port = args.port or random.randint(20000, 59999)
    total = 2 * (args.frames + args.warmup)
    proc = _start_responder(port, total)
    try:
        bus = _bus(port)
        try:
            figures = _measure(_Client(bus), args.frames, args.warmup)
        finally:
            bus.shutdown()
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    figures.update({"interface": "udp_multicast", "hop_limit": 0, "group": DEFAULT_UDP_GROUP, "port": port,
                    "cpus": os.cpu_count(), "load_1min": round(os.getloadavg()[0], 2)})
    print(f"bench can: command->feedback (0x111 -> 0x221, cantools both ends) median "
          f"{figures['codec_median_us']:.0f} us, p99 {figures['codec_p99_us']:.0f} us, max "
          f"{figures['codec_max_us']:.0f} us; raw echo median {figures['raw_median_us']:.0f} us, p99 "
          f"{figures['raw_p99_us']:.0f} us; {figures['lost']} lost of {2 * args.frames}")
    if args.json:
        with open(args.json, "w") as fh:
            fh.write(json_dumps(figures, indent=2))
    return 0


def _measure(client: _Client, frames: int, warmup: int) -> dict:
    codec_us, raw_us, lost = [], [], 0
    for seq in range(frames + warmup):
        c = client.codec_round_trip(seq)           # interleaved: both see the same load
        r = client.raw_round_trip(seq)
        if seq < warmup:
            continue
        lost += (c is None) + (r is None)
        if c is not None:
            codec_us.append(c)
        if r is not None:
            raw_us.append(r)
    if len(codec_us) < frames // 2 or len(raw_us) < frames // 2:
        raise CliError(f"too many frames lost ({lost} of {2 * frames}): is multicast on this host working?")
    codec_us.sort()
    raw_us.sort()
    out = {"frames": frames, "lost": lost}
    for name, xs in (("codec", codec_us), ("raw", raw_us)):
        out.update({f"{name}_median_us": round(_percentile(xs, 0.5), 1),
                    f"{name}_p99_us": round(_percentile(xs, 0.99), 1), f"{name}_max_us": round(xs[-1], 1)})
    out["codec_over_raw_median"] = round(out["codec_median_us"] / out["raw_median_us"], 3)
    return out


def _respond(port: int, total: int, idle_s: float = 5.0) -> int:
    """The child: answer until ``total`` requests were served or nothing came for ``idle_s``."""
    import can

    from drivers.scout.codec import MOTION_COMMAND, MOTION_STATE, Decoded, ScoutCodec
    bus = _bus(port)
    codec = ScoutCodec()
    print("ready", flush=True)
    served = 0
    try:
        while served < total:
            msg = bus.recv(timeout=idle_s)
            if msg is None:
                break
            if msg.arbitration_id == RAW_REQUEST:
                bus.send(can.Message(arbitration_id=RAW_REPLY, data=msg.data, is_extended_id=False))
                served += 1
            elif msg.arbitration_id == MOTION_COMMAND:
                r = codec.decode(msg)
                if isinstance(r, Decoded):
                    bus.send(codec.encode(MOTION_STATE, {k: r.signals[k] for k in
                                                         ("linear_velocity_mps", "angular_velocity_radps")}))
                    served += 1
    finally:
        bus.shutdown()
    return 0


if __name__ == "__main__" and len(sys.argv) == 4 and sys.argv[1] == "--responder":
    sys.exit(_respond(int(sys.argv[2]), int(sys.argv[3])))
