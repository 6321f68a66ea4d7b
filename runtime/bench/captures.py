"""The captures the lidar benchmarks use when given none: generated, not read from a checkout's tests/ (an
installed hexplore has none). The simulated VLP-16 (drivers/sim/vlp16.py: real 1206-byte packets, correct
azimuths and timestamps) stands still at the bundled map's start for ``seconds`` and the packets are written as a
classic pcap, as the sensor would send them (192.168.1.201 -> 255.255.255.255:2368)."""
from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np



def bundled_map() -> Path:
    """The map shipped with the simulator (package data of ``drivers.sim``)."""
    import drivers.sim
    return Path(drivers.sim.__file__).resolve().parent / "maps" / "dm_train_img_1605_c10.yaml"


def generated_capture(path: Path, return_mode: str = "strongest", seconds: float = 2.0, seed: int = 0) -> Path:
    from drivers.sim.sim_config import SIM_EPOCH_S, SimSensorConfig
    from drivers.sim.vlp16 import SimVlp16
    from drivers.sim.world import PoseHistory, World
    from drivers.vlp16.pcap import PcapWriter
    sim = SimSensorConfig()
    sim = dataclasses.replace(sim, vlp16=dataclasses.replace(sim.vlp16, return_mode=return_mode),
                              range=dataclasses.replace(sim.range, max_range_m=30.0))
    world = World.from_yaml(bundled_map(), wall_height_m=sim.world.wall_height_m)
    history = PoseHistory(0.0, world.start, keep=4)
    history.append(seconds + 1.0, world.start)
    sensor = SimVlp16.from_world(world, sim, np.random.default_rng(seed), epoch_s=SIM_EPOCH_S)
    batch = sensor.packets_until(seconds, history)
    path.parent.mkdir(parents=True, exist_ok=True)
    with PcapWriter(path, src=("192.168.1.201", 2368), dst=("255.255.255.255", 2368)) as pcap:
        for payload, stamp in zip(batch.payloads(), batch.send_s.tolist()):
            pcap.write(payload, SIM_EPOCH_S + stamp)
    return path
