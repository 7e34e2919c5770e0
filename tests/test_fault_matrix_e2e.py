"""Reduced fault matrix (issue 7) on real processes: `sitl-stub` and `companion run` over UDP.

A short crossing (two UAVs whose straight lines cross, one obstacle near UAV 1's line, about
a minute from the ground) is flown under three cells of `scripts/fault-matrix`: the required
combination (10 % loss both ways, 100 +-20 ms latency, 2 m GPS noise with 10 m glitches),
a 10 s link cut of UAV 1 and a daemon SIGKILL with a restart 2 s later. Each flight is judged
on the stub's truth log: every vehicle arrives, no danger entry, and the vehicles did come
inside each other's warning ring and the obstacle's, so the avoidance was exercised.

The three flights start together (a module fixture, one thread each) and each test waits
for its own, as in tests/test_e2e_figs.py: xdist would otherwise fly them one after another.
"""

from __future__ import annotations

import dataclasses
import json
import re
from collections.abc import Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

import pytest

from benchmarks.fault_matrix import CELLS
from benchmarks.faultrun import Cell, Result, fly, tracks_from_truth
from companion.config import PlannerConfig
from companion.daemon import STATE_SAVE_PERIOD_S
from companion.report import compute_report

pytestmark = pytest.mark.integration

# Two 300 m legs crossing at right angles; UAV 1 passes a 20 m obstacle at 10 m from its
# danger disk. In `companion simulate` UAV 1 yields to UAV 2 and escapes round the obstacle:
# closest approach 53 m, obstacle clearance 15 m, all arrived after 56 s.
CROSSING = """\
[origin]
lat_deg = -35.363261
lon_deg = 149.165230
alt_m = 584.0

[[vehicle]]
system_id = 1
link = "udpout:127.0.0.1:14551"
start = { east_m = 0.0, north_m = 0.0, up_m = 0.0 }
goal = { east_m = 300.0, north_m = 0.0, up_m = 10.0 }

[[vehicle]]
system_id = 2
link = "udpout:127.0.0.1:14552"
start = { east_m = 150.0, north_m = -150.0, up_m = 0.0 }
goal = { east_m = 150.0, north_m = 150.0, up_m = 10.0 }

[[obstacle]]
name = "o1"
center = { east_m = 80.0, north_m = 30.0 }
danger_radius_m = 20.0
"""
FLIGHT_TIMEOUT_S = 150.0  # about 65 s each on a quiet machine; the rest is for a busy one
# After the daemon's start: well into the cruise (a loaded machine takes longer to get there), so
# that what a restart without its state would lose is more than a SIGKILL may lose.
KILL_AT_S = 38.0
CUT_AT_S = 15.0  # after the stub's start: UAV 1 is cruising towards the obstacle
CUT_FOR_S = 10.0  # the full-size matrix's cut
SEED = 1

PLANNER = PlannerConfig()
V_MAX_MPS = PLANNER.max_speed_mps
# Travelled distance a SIGKILL may lose per vehicle: up to STATE_SAVE_PERIOD_S since the last
# save, then the restart gap, in which the stub holds the last velocity for its guided
# timeout (3 s) and brakes (~2 s). A restart that forgot the state directory loses everything
# flown before the kill, which the test makes sure is more than this.
LOST_PER_VEHICLE_MAX_M = (STATE_SAVE_PERIOD_S + 3.0 + 2.0) * V_MAX_MPS
# The daemon adds horizontal steps between GPS fixes (10 Hz); the truth log samples the same
# path at 50 Hz, so it can only read a little longer.
TRAVELLED_OVER_TRUTH_MAX = 1.05


def _cell(name: str) -> Cell:
    """The cell of `scripts/fault-matrix` called ``name``."""
    return next(c for c in CELLS if c.name == name)


FLIGHT_CELLS = {
    "required": _cell("10 % + 100 ms + 2 m"),
    "link_cut": dataclasses.replace(_cell("link cut 10 s (UAV 1)"), link_cut_at_s=CUT_AT_S,
                                    link_cut_for_s=CUT_FOR_S),
    "sigkill": dataclasses.replace(_cell("daemon SIGKILL + restart"), sigkill_at_s=KILL_AT_S),
}


def _fly(name: str, tmp: Path) -> Result:
    src = tmp / "crossing.toml"
    src.write_text(CROSSING, encoding="utf-8")
    return fly(src, FLIGHT_CELLS[name], tmp / "run", timeout_s=FLIGHT_TIMEOUT_S, seed=SEED)


@pytest.fixture(scope="module")
def flights(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, tuple[Future[Result], Path]]]:
    """Every flight of this module, started at once; each cleans up its own processes."""
    with ThreadPoolExecutor(len(FLIGHT_CELLS)) as pool:
        out: dict[str, tuple[Future[Result], Path]] = {}
        for name in FLIGHT_CELLS:
            tmp = tmp_path_factory.mktemp(name)
            out[name] = (pool.submit(_fly, name, tmp), tmp / "run")
        yield out


def assert_safe_and_exercised(r: Result) -> None:
    """All arrived, no danger entry, and both hazards were close enough to act on."""
    assert r.arrived == r.vehicles == 2, r
    assert r.danger_entries == 0, r
    assert not any(n.startswith("timeout") for n in r.notes), r
    assert r.min_separation_m is not None
    assert r.min_separation_m < PLANNER.danger_radius_m + PLANNER.warning_band_m, r
    assert r.min_clearance_m is not None
    assert r.min_clearance_m < PLANNER.obstacle_warning_band_m, r


def test_required_cell_loss_latency_and_gps_noise(
        flights: dict[str, tuple[Future[Result], Path]]) -> None:
    r = flights["required"][0].result()
    assert_safe_and_exercised(r)
    assert r.daemon_rc == [0], r


def test_link_cut_vehicle_goes_stale_and_is_taken_back(
        flights: dict[str, tuple[Future[Result], Path]]) -> None:
    r, run = flights["link_cut"][0].result(), flights["link_cut"][1]
    assert_safe_and_exercised(r)
    assert r.daemon_rc == [0], r
    links = re.findall(r"sysid (\d+): link: \S+ -> (\w+)", (run / "daemon.log").read_text())
    uav1 = [state for sid, state in links if sid == "1"]
    # Noticed (stale, then lost after 5 s without a position) and taken back once it is heard.
    assert "stale" in uav1 and "lost" in uav1[uav1.index("stale"):], uav1
    assert uav1[-1] == "healthy", uav1
    assert "lost" not in [state for sid, state in links if sid == "2"], links


def test_sigkill_restart_resumes_travelled_distance_from_state_dir(
        flights: dict[str, tuple[Future[Result], Path]]) -> None:
    r, run = flights["sigkill"][0].result(), flights["sigkill"][1]
    assert_safe_and_exercised(r)
    assert r.daemon_rc == [-9, 0], r
    before, after = r.travelled_before_kill_m, r.travelled_after_restart_m
    assert before is not None and after is not None, r
    # Enough was flown before the kill that forgetting it could not pass the check below.
    assert before > r.vehicles * LOST_PER_VEHICLE_MAX_M, r
    tracks, pcfg, obstacles = tracks_from_truth(run / "truth.jsonl", run / "crossing.toml")
    truth = {int(v["id"]): float(v["path_length_m"])
             for v in compute_report(tracks, pcfg, obstacles)["vehicles"]}
    # Saved as "SYSID@LINK"; the system ids are unique here, so they are the truth's ids.
    saved = {int(k.split("@", 1)[0]): float(v) for k, v in
             json.loads((run / "state" / "travelled.json").read_text()).items()}
    assert saved.keys() == truth.keys()
    for sid, path_m in truth.items():
        assert path_m - LOST_PER_VEHICLE_MAX_M <= saved[sid] <= path_m * TRAVELLED_OVER_TRUTH_MAX, (
            sid, saved, truth)
