"""PX4 and ArduPilot through the same crossing, on real processes, at each one's stream load.

The fault-matrix crossing (two UAVs whose lines cross, one obstacle) is flown by
`companion run` with auto take-off against `sitl-stub` as PX4 (its onboard link's default
load, ~400 frames/s a vehicle; NAV_TAKEOFF read as PX4 reads it) and as ArduCopter (SRn
defaults), both at once. Judged on the stub's truth log: every vehicle arrives, no danger
entry; and on the daemon's log: no position dropped for budget, no vehicle ever stale, the
take-off never started over, PX4's unused streams switched off.
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

import pytest

from benchmarks.faultrun import Cell, Result, fly
from tests.test_fault_matrix_e2e import CROSSING, FLIGHT_TIMEOUT_S

pytestmark = pytest.mark.integration

AUTOPILOTS = ("px4", "ardupilot")


@pytest.fixture(scope="module")
def flights(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, tuple[Result, Path]]]:
    root = tmp_path_factory.mktemp("px4")
    src = root / "crossing.toml"
    src.write_text(CROSSING)
    with ThreadPoolExecutor(len(AUTOPILOTS)) as ex:
        futs: dict[str, tuple[Future[Result], Path]] = {
            ap: (ex.submit(fly, src, Cell(ap), root / ap, timeout_s=FLIGHT_TIMEOUT_S,
                           autopilot=ap), root / ap) for ap in AUTOPILOTS}
        yield {ap: (f.result(), d) for ap, (f, d) in futs.items()}


@pytest.mark.parametrize("autopilot", AUTOPILOTS)
def test_the_crossing_is_flown_at_the_autopilots_own_stream_load(
        flights: dict[str, tuple[Result, Path]], autopilot: str) -> None:
    r, out = flights[autopilot]
    assert r.arrived == r.vehicles == 2, r
    assert r.danger_entries == 0, r
    log = (out / "daemon.log").read_text()
    assert "Traceback" not in log
    stopped = [ln for ln in log.splitlines() if "stopped:" in ln][-1]
    assert re.search(r"ingress_dropped 0\b", stopped), stopped
    assert "-> stale" not in log and "-> lost" not in log
    assert "starting over" not in log  # the take-off was flown once, in the autopilot's form
    if autopilot == "px4":
        for mid in (30, 31, 32, 105, 331):  # SET_MESSAGE_INTERVAL -1 acknowledged
            assert f"interval: message {mid}: result 0" in log, mid
        assert "flying: in OFFBOARD" in log
