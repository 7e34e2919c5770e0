"""Manned traffic and altitude layers on real processes: `sitl-stub` and `companion run` over UDP.

Three flights, judged on the stub's truth log (the aircraft are in it too):
- an aircraft at 60 m/s crosses UAV 1's path at its altitude when UAV 1 gets there: UAV 1
  keeps out of the protection volume (300 m, 100 m) and still arrives;
- the same aircraft 150 m above: no manoeuvre (UAV 1 flies its straight line, at cruise);
- two UAVs on crossing paths at 20 m and 80 m: both fly straight through the crossing.

The flights start together (a module fixture, one thread each) as in test_fault_matrix_e2e.
"""

from __future__ import annotations

from collections.abc import Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest

from benchmarks.faultrun import fly_config, tracks_from_truth
from companion.config import TrafficConfig, load_config
from companion.demo import free_udp_ports
from companion.report import compute_report

pytestmark = pytest.mark.integration

ORIGIN = """\
[origin]
lat_deg = -35.363261
lon_deg = 149.165230
alt_m = 584.0

[stub]
position_estimate_s = 1.0
takeoff_ready_s = 2.0

[planner]
max_climb_mps = 4.0

[daemon]
auto_takeoff = true
takeoff_alt_m = 20.0
exit_when_arrived = true
"""
# UAV 1 flies 600 m north at 20 m. It leaves the ground about 5 s after the stub starts,
# climbs for about 10 s and then needs about 60 s at 10 m/s: it is at the crossing point
# (north 300 m) some 45 s after the stub's start. The aircraft flies east along north 300 m
# at 60 m/s and passes the crossing point 45 s after the start: flying straight, UAV 1
# would be within 300 m of it for about half a minute either side.
AIRCRAFT_SPEED_MPS = 60.0
CROSS_AT_S = 45.0
CROSS_NORTH_M = 300.0
UAV_ALT_M = 20.0
HIGH_ABOVE_M = 150.0
FLIGHT_TIMEOUT_S = 200.0
STRAIGHT_MAX_M = 5.0  # a straight flight's largest cross-track error on the truth


def _uav_and_aircraft(up_m: float) -> str:
    port = free_udp_ports(1)[0]
    return ORIGIN + f"""
[[vehicle]]
system_id = 1
link = "udpout:127.0.0.1:{port}"
start = {{ east_m = 0.0, north_m = 0.0, up_m = 0.0 }}
goal = {{ east_m = 0.0, north_m = 600.0, up_m = {UAV_ALT_M} }}

[[traffic]]
icao = 0xABC123
callsign = "N123AB"
start = {{ east_m = {-AIRCRAFT_SPEED_MPS * CROSS_AT_S}, north_m = {CROSS_NORTH_M}, up_m = {up_m} }}
velocity = {{ east_mps = {AIRCRAFT_SPEED_MPS}, north_mps = 0.0, up_mps = 0.0 }}
"""


def _layers() -> str:
    p1, p2 = free_udp_ports(2)
    return ORIGIN + f"""
[[vehicle]]
system_id = 1
link = "udpout:127.0.0.1:{p1}"
start = {{ east_m = 0.0, north_m = 0.0, up_m = 0.0 }}
goal = {{ east_m = 0.0, north_m = 600.0, up_m = 20.0 }}

[[vehicle]]
system_id = 2
link = "udpout:127.0.0.1:{p2}"
start = {{ east_m = -300.0, north_m = 300.0, up_m = 0.0 }}
goal = {{ east_m = 300.0, north_m = 300.0, up_m = 80.0 }}
"""


FLIGHTS = {
    "level": lambda: _uav_and_aircraft(UAV_ALT_M),
    "above": lambda: _uav_and_aircraft(UAV_ALT_M + HIGH_ABOVE_M),
    "layers": _layers,
}


def _fly(name: str, tmp: Path) -> Path:
    cfg = tmp / f"{name}.toml"
    cfg.write_text(FLIGHTS[name](), encoding="utf-8")
    rc = fly_config(cfg, tmp, timeout_s=FLIGHT_TIMEOUT_S)
    assert rc == [0], (name, rc, (tmp / "daemon.log").read_text()[-3000:])
    return cfg


@pytest.fixture(scope="module")
def flights(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, tuple[Future[Path], Path]]]:
    """Every flight of this module, started at once; each cleans up its own processes."""
    with ThreadPoolExecutor(len(FLIGHTS)) as pool:
        out: dict[str, tuple[Future[Path], Path]] = {}
        for name in FLIGHTS:
            tmp = tmp_path_factory.mktemp(name)
            out[name] = (pool.submit(_fly, name, tmp), tmp)
        yield out


def _report(cfg: Path, run: Path) -> dict[str, object]:
    tracks, pcfg, obstacles = tracks_from_truth(run / "truth.jsonl", cfg)
    return compute_report(tracks, pcfg, obstacles, adsb=load_config(cfg).adsb)


def _cruise(run: Path, cfg: Path) -> tuple[np.ndarray, np.ndarray]:
    """Truth positions (T, N, 3) and the aircraft's (T, 3) once UAV 1 is cruising."""
    tracks, _, _ = tracks_from_truth(run / "truth.jsonl", cfg)
    assert tracks.traffic is not None
    return tracks.pos[:, 0], tracks.traffic[:, 0]


def test_aircraft_at_our_altitude_is_avoided_without_entering_its_protection_volume(
        flights: dict[str, tuple[Future[Path], Path]]) -> None:
    cfg = flights["level"][0].result()
    run = flights["level"][1]
    rep = _report(cfg, run)
    system = rep["system"]
    assert isinstance(system, dict)
    assert system["all_reached"], rep
    assert system["danger_entries_traffic"] == 0, rep
    prot = TrafficConfig().protect_horizontal_m
    assert system["min_traffic_distance_m"] is not None
    assert system["min_traffic_distance_m"] >= prot, rep
    # The threat was seen and logged once, with the aircraft's address.
    log = (run / "daemon.log").read_text()
    assert log.count("traffic ABC123 (N123AB): closest predicted approach") == 1, log[-3000:]
    # It was a real conflict: UAV 1 got near the crossing while the aircraft went by, and was
    # held back or pushed aside (a straight flight at cruise would have met it).
    uav, air = _cruise(run, cfg)
    ok = ~np.isnan(uav[:, 0])
    dist_line = np.abs(uav[ok, 1] - CROSS_NORTH_M)
    h = np.hypot(*(uav[ok, :2] - air[ok, :2]).T)
    assert float(dist_line.min()) < 50.0  # it crossed the aircraft's line in the end
    assert float(h.min()) < prot + TrafficConfig().warning_band_m, rep  # it came close


def test_aircraft_150_m_above_causes_no_manoeuvre(
        flights: dict[str, tuple[Future[Path], Path]]) -> None:
    cfg = flights["above"][0].result()
    run = flights["above"][1]
    rep = _report(cfg, run)
    system = rep["system"]
    assert isinstance(system, dict)
    assert system["all_reached"], rep
    assert system["danger_entries_traffic"] == 0, rep
    uav, air = _cruise(run, cfg)
    ok = ~np.isnan(uav[:, 0])
    # Passed right under it: within the protection radius horizontally, 150 m below.
    h = np.hypot(*(uav[ok, :2] - air[ok, :2]).T)
    assert float(h.min()) < TrafficConfig().protect_horizontal_m, rep
    assert float(np.abs(uav[ok, 0]).max()) < STRAIGHT_MAX_M, rep  # no side step
    vehicles = rep["vehicles"]
    assert isinstance(vehicles, list)
    # No hold either: the 600 m at cruise, plus the climb and the slowing down at the goal.
    assert vehicles[0]["time_to_goal_s"] < 100.0, rep


def test_crossing_uavs_at_20_and_80_m_fly_straight(
        flights: dict[str, tuple[Future[Path], Path]]) -> None:
    cfg = flights["layers"][0].result()
    run = flights["layers"][1]
    rep = _report(cfg, run)
    system = rep["system"]
    assert isinstance(system, dict)
    assert system["all_reached"], rep
    assert system["danger_entries"] == 0, rep
    vehicles = rep["vehicles"]
    assert isinstance(vehicles, list)
    for v in vehicles:
        assert v["max_cross_track_m"] < STRAIGHT_MAX_M, rep
        assert not v.get("yielded", False)
    tracks, _, _ = tracks_from_truth(run / "truth.jsonl", cfg)
    xy = tracks.pos[:, :, :2]
    h = np.hypot(*(xy[:, 0] - xy[:, 1]).T)
    # They did cross: horizontally closer than r_u, one above the other.
    assert float(np.nanmin(h)) < load_config(cfg).planner.danger_radius_m, rep
