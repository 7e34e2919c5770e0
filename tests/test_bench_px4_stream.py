"""benchmarks/bench_px4_stream.py on one PX4 vehicle at its full onboard stream (real processes).

The daemon takes every position while ~350 frames/s of PX4's default mix reach it.
"""

from __future__ import annotations

import pytest

from benchmarks.bench_px4_stream import bench

pytestmark = pytest.mark.integration


def test_one_px4_vehicle_at_full_stream_load_loses_no_position() -> None:
    r = bench(1, 3.0, keep_streams=True)
    assert r["frames_in_per_vehicle_s"] > 250.0  # PX4's onboard load reached the daemon
    assert r["positions_per_vehicle_s"] >= 9.0  # GLOBAL_POSITION_INT at the 10 Hz asked
    assert r["ingress_dropped"] == 0 and r["bad_crc"] == 0 and r["rejected"] == 0
    assert r["vehicles_ever_not_healthy"] == 0
