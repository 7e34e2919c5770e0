"""Hostile input from the vehicles' own addresses, on real processes (benchmarks/hostile.py).

`sitl-stub` and `companion run` talk through a relay that forwards both ways and injects
300 hostile datagrams/s from each vehicle's address as the daemon sees it: random bytes,
damaged and replayed real datagrams, valid frames with impossible values, 60 kB datagrams.
The fault-matrix crossing (two UAVs, one obstacle; UAV 2 starts 30 m nearer) is flown clean,
hostile with signing off and hostile with signing on, at once (one thread each). Judged on the
stub's truth log: all arrive within 1.2x the clean flight's time, no danger entry, no
traceback, and pymavlink writes nothing into the log.
"""

from __future__ import annotations

from collections.abc import Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

import pytest

from benchmarks.hostile import Flight, fly, rejections
from tests.test_fault_matrix_e2e import CROSSING, FLIGHT_TIMEOUT_S

pytestmark = pytest.mark.integration

RATE_PER_S = 300.0
SEED = 3
TIME_RATIO_MAX = 1.2  # the target: hostile flight time against the clean one
# The two UAVs fly the same distance to where they meet, so Algorithm 1's yielder is whichever
# took off later, by a second or two: on a loaded machine the hostile flight's UAV 2 once took
# off 2.6 s after UAV 1 (ArduCopter refuses a take-off for a while after arming), yielded in
# UAV 1's place and flew 31 % longer. A tie this wide (the lower id yields) makes every flight
# give way the same way, so the time ratio compares like with like.
SAME_YIELDER = "\n[planner]\nyield_tie_m = 60.0\n"
# The fault-matrix crossing has UAV 2 reach the crossing about 3 s before UAV 1 (which rounds
# the obstacle); UAV 2 taking off 3-4 s late (a second ArduCopter take-off refusal on a loaded
# machine) made them meet at the same moment, where the yielder then stopped and backed off
# 25 m: one CI flight took 1.24x the clean one. The give-way now slows instead
# (tests/test_giveway.py), but 5 s late still costs the yielder about 5 s. Started 30 m nearer
# (about 3 s more lead), UAV 2 still crosses UAV 1's warning band and UAV 1 still yields, and
# a take-off offset of up to 5 s either way moves the flight by little more than the offset
# itself (the same config in simulation, either start moved back: 43.9 s on time, 44.4-47.8 s).
UAV2_START = "east_m = 150.0, north_m = -150.0, up_m = 0.0"
UAV2_START_NEARER = "east_m = 150.0, north_m = -120.0, up_m = 0.0"
HOSTILE_CROSSING = CROSSING.replace(UAV2_START, UAV2_START_NEARER)


@pytest.fixture(scope="module")
def flights(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, tuple[Flight, Path]]]:
    root = tmp_path_factory.mktemp("hostile")
    src = root / "crossing.toml"
    assert UAV2_START in CROSSING
    src.write_text(HOSTILE_CROSSING + SAME_YIELDER)
    runs = {"clean": (0.0, False), "unsigned": (RATE_PER_S, False), "signed": (RATE_PER_S, True)}
    with ThreadPoolExecutor(len(runs)) as ex:
        futs: dict[str, tuple[Future[Flight], Path]] = {
            name: (ex.submit(fly, src, root / name, rate_per_s=rate, signing=signing, seed=SEED,
                             timeout_s=FLIGHT_TIMEOUT_S), root / name)
            for name, (rate, signing) in runs.items()}
        yield {name: (f.result(), d) for name, (f, d) in futs.items()}


@pytest.mark.parametrize("name", ["unsigned", "signed"])
def test_hostile_datagrams_change_nothing_of_the_flight(
        flights: dict[str, tuple[Flight, Path]], name: str) -> None:
    clean = flights["clean"][0].result
    assert clean.arrived == clean.vehicles == 2, clean
    flight, out = flights[name]
    r = flight.result
    assert sum(flight.injected.values()) >= 0.8 * RATE_PER_S * clean.duration_s, flight.injected
    assert flight.injected["oversized"] > 0 and flight.injected["replayed"] > 0
    assert r.arrived == r.vehicles == 2, r
    assert r.danger_entries == 0, r
    assert r.duration_s <= TIME_RATIO_MAX * clean.duration_s, (r.duration_s, clean.duration_s)
    log = (out / "daemon.log").read_text()
    assert "Traceback" not in log
    assert "pymavlink" not in log and "new stream" not in log and "old timestamp" not in log
    assert "reboot" not in log  # no replayed position passed for an autopilot reboot
    rej = rejections(out / "daemon.log")
    assert rej.get("oversized_datagram", 0) > 0
    if name == "signed":
        assert rej.get("sig_unsigned", 0) + rej.get("sig_wrong_key", 0) > 0, rej
        assert rej.get("sig_replayed", 0) > 0, rej
    else:
        assert rej.get("position_out_of_order", 0) > 0, rej  # the replayed positions
        assert rej.get("bad_crc", 0) > 0, rej
