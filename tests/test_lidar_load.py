"""The lidar ingest thread under load: the dual-return capture looped with re-stamped times, sent by another
process over loopback UDP at N x real time; nothing may be dropped (sent - received, plus SO_RXQ_OVFL)."""
from __future__ import annotations


import pytest

from runtime.bench.ingest import looped_payloads, run_load
from tests.conftest import FIXTURES

DUAL = FIXTURES / "vlp16" / "floriantimm_vlp16_dual.pcap"


def test_looped_capture_is_one_gap_free_stream():
    payloads, offsets, loop_s = looped_payloads(DUAL)
    assert len(payloads) > 1000 and all(len(p) == 1206 for p in payloads)
    assert offsets[0] == 0.0 and offsets == sorted(offsets) and loop_s > offsets[-1]
    assert payloads[0][1204] == 0x39                          # dual return


def test_ingest_keeps_up_at_twice_real_time_briefly():
    result = run_load(DUAL, speed=2.0, seconds=4.0)
    assert result.sent > 4000
    assert result.drops == 0 and result.received == result.sent
    assert result.revolutions > 10


@pytest.mark.slow
@pytest.mark.parametrize("speed, seconds", [(2.0, 60.0), (10.0, 20.0)])
def test_ingest_under_load_drops_nothing(speed, seconds):
    result = run_load(DUAL, speed=speed, seconds=seconds)
    print(result.as_dict())
    assert result.sent > 0.8 * speed * seconds * 1100        # the capture's own rate is ~1,160 packets/s
    assert result.drops == 0, result.as_dict()
