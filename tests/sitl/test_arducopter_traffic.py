"""ArduCopter's own simulated ADS-B traffic, heard and avoided by the daemon.

Each ArduCopter runs ArduPilot's ADS-B simulator (``--serial5=sim:adsb``): SIM_ADSB_COUNT
aircraft at random within SIM_ADSB_RADIUS of the vehicle, at SIM_ADSB_ALT, flying 2-35 m/s
(home altitude near 0 m). Vehicle 1's aircraft fly at its height, vehicle 2's far above the
vertical band (vehicle 1's low aircraft may still come at vehicle 2, 300 m away: a real
threat to it too). ArduCopter sends ADSB_VEHICLE on a link only when that link asks; the monitor
asks on SERIAL1 to see what ArduCopter reports, the daemon on SERIAL0.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import pymap3d

from tests.sitl import upload
from tests.sitl.autopilots import AP_HOME
from tests.sitl.common import daemon_block, homes, origin_block
from tests.sitl.flight import Flight, vehicle_block
from tests.sitl.monitor import Report

HOME0 = (AP_HOME[0], AP_HOME[1], 0.0)  # near sea level: the simulator's slow aircraft
UAV_UP_M = 30.0
LOW_ALT_M = 30.0  # vehicle 1's aircraft, AMSL: at the UAVs' height
HIGH_ALT_M = 400.0  # vehicle 2's aircraft: 370 m above, far outside the vertical band
PROTECT_H_M = 40.0
PROTECT_V_M = 20.0
MIN_ALT_M = 6.0  # the descend action's floor
ADSB_RADIUS_M = 200.0
ADSB_COUNT = 8  # per vehicle; ArduCopter reports each at most once a second
# Flown this long after take-off, then judged. The descend action needs one of ArduPilot's
# random aircraft to bring its predicted volume onto vehicle 1: in one 75 s watch only 3
# aircraft were threats and none did (drop 0 m; the rerun had 9). Longer, more do.
WATCH_S = 120.0
REPORT_SKEW_S = 2.0  # ArduCopter sends its list round robin, link by link (0.8 s a pass)
POSITION_MATCH_M = 3.0  # a logged report is where ArduCopter said the aircraft was
DESCENT_SEEN_M = 5.0  # the descend action aims below the volume (cruise holds within 1 m)
DESCENT_CMD_MPS = 0.3  # a commanded vertical speed below this is the descend action
DESCENT_CMD_MIN_M = 1.5  # the daemon took the action: beyond the cruise's 1 m hold
FOLLOW_FRACTION = 0.5  # ArduCopter's own altitude drops at least this share of the command


def commanded_drop_m(steps: list[dict[str, Any]], sysid: int, cruise_from_m: float) -> float:
    """The deepest descent the daemon commanded one vehicle in one go after its climb (m).

    Integrates the commanded vertical speed (ENU, m/s) over each run of downward commands.
    """
    best = run = 0.0
    t_prev: float | None = None
    up = False
    for rec in steps:
        v = next((v for v in rec["vehicles"] if v["sysid"] == sysid), None)
        if v is None:
            continue
        up = up or v["pos"][2] > cruise_from_m
        vz = v["cmd"][2] if v["cmd"] is not None else None
        if up and t_prev is not None and vz is not None and vz < -DESCENT_CMD_MPS:
            run += -vz * (rec["t"] - t_prev)
            best = max(best, run)
        else:
            run = 0.0
        t_prev = rec["t"]
    return best


def _enu(r: Report) -> np.ndarray:
    e, n, u = pymap3d.geodetic2enu(r.lat_deg, r.lon_deg, r.alt_m, *HOME0)
    return np.array([e, n, u])


def test_arducopter_adsb_traffic_heard_logged_and_avoided() -> None:
    starts = [(0.0, 0.0), (0.0, 300.0)]
    goals = [(300.0, 0.0), (300.0, 300.0)]
    adsb = {"SERIAL5_PROTOCOL": 2, "ADSB_TYPE": 1, "SIM_ADSB_TYPES": 1,
            "SIM_ADSB_RADIUS": ADSB_RADIUS_M, "ADSB_LIST_RADIUS": 1.5 * ADSB_RADIUS_M}
    with Flight("arducopter-adsb") as f:
        aps = [f.arducopter(i, h, params={**adsb, "SIM_ADSB_ALT": alt},
                            extra_args=("--serial5=sim:adsb",))
               for i, (h, alt) in enumerate(zip(homes(HOME0, starts), (LOW_ALT_M, HIGH_ALT_M),
                                                strict=True))]
        for ap in aps:
            conn = upload.connect(f"tcp:127.0.0.1:{ap.serial0}")
            try:  # at run time only: in a defaults file it makes SERIAL1 the ADS-B device
                upload.param_set(conn, ap.sysid, "SIM_ADSB_COUNT", ADSB_COUNT)
            finally:
                conn.close()
        cfg = origin_block(HOME0) + daemon_block(f, takeoff_alt_m=str(UAV_UP_M),
                                                exit_when_arrived="false")
        cfg += (f"[planner]\nmin_altitude_m = {MIN_ALT_M}\n[adsb]\nprotect_horizontal_m = {PROTECT_H_M}\n"
                f"protect_vertical_m = {PROTECT_V_M}\nlookahead_s = 20.0\nwarning_band_m = 40.0\n"
                'action = "descend"\n')
        for ap, g in zip(aps, goals, strict=True):
            cfg += vehicle_block(ap.sysid, ap.daemon_link, (g[0], g[1], UAV_UP_M))
        f.start_daemon(cfg)
        mons = [f.monitor(ap, adsb_rate_hz=10.0) for ap in aps]
        for m in mons:
            f.wait_for(m, lambda m: any(s.rel_alt_m > UAV_UP_M - 3.0 for s in m.samples), 150.0,
                       "take-off")
        time.sleep(WATCH_S)
        t_stop = time.time()
        f.stop_daemon()
        # What ArduCopter reported while the daemon listened (a report is on both links
        # within a few hundred ms of each other; the monitor goes on after the stop).
        seen = {m.sysid: {r.icao for r in m.traffic if r.t < t_stop - REPORT_SKEW_S} for m in mons}
        logged = f.records("traffic")
        threats = f.events("traffic")
        # Every aircraft ArduCopter reported on the monitor's link reached the flight log.
        icaos_logged = {int(r["icao"]) for r in logged}
        t_uav = f.tracks(HOME0)
        up1 = [s for s in mons[0].samples if s.rel_alt_m > UAV_UP_M - 3.0]
        low_alts = [s.rel_alt_m for s in mons[0].samples if up1 and s.t > up1[0].t]
        # Each logged report is at the position ArduCopter gave for that aircraft.
        reports: dict[int, np.ndarray] = {}
        for m in mons:
            for r in m.traffic:
                reports.setdefault(r.icao, np.zeros((0, 3)))
                reports[r.icao] = np.vstack([reports[r.icao], _enu(r)])
        misses = []
        for rec in logged:
            got = reports.get(int(rec["icao"]))
            if got is None or rec["enu"][2] is None:
                continue
            misses.append(float(np.min(np.linalg.norm(got - np.array(rec["enu"]), axis=1))))
        # Closest approaches of the UAVs to the aircraft they were told of (for the table).
        closest = np.inf
        entries = 0
        for track in t_uav:
            for icao in reports:
                for m in mons:
                    rs = [r for r in m.traffic if r.icao == icao]
                    if not rs:
                        continue
                    tt = np.array([r.t for r in rs])
                    ok = (tt >= track.t[0]) & (tt <= track.t[-1])
                    if not ok.any():
                        continue
                    uav = track.at(tt[ok])
                    ac = np.array([_enu(r) for r, k in zip(rs, ok, strict=True) if k])
                    h = np.hypot(*(uav[:, :2] - ac[:, :2]).T)
                    v = np.abs(uav[:, 2] - ac[:, 2])
                    closest = min(closest, float(np.min(np.hypot(h, v))))
                    entries += int(bool(((h < PROTECT_H_M) & (v < PROTECT_V_M)).any()))
        threat_icaos = {int(str(e["detail"]["icao"]), 16) for e in threats}
        f.report({"autopilot": "ArduCopter", "vehicles": 2, "arrived": None,
                  "min_separation_m": round(closest, 1), "clearance_m": None, "entries": entries,
                  "notes": f"{len(icaos_logged)} aircraft heard, {len(threat_icaos)} threats; "
                           "separation and entries: UAV to aircraft"})
        assert seen[1] and seen[2], seen  # ArduCopter reported aircraft on the monitor's link
        assert seen[1] | seen[2] <= icaos_logged, (seen, icaos_logged)
        assert misses and float(np.median(misses)) < POSITION_MATCH_M, misses
        # Acting on the aircraft at the UAVs' height, ignoring those above the band.
        # The two simulators draw ICAO addresses from one small range: an address both
        # reported is two aircraft under one name (the daemon merges by ICAO, as it should
        # for real traffic), so it is left out of who-was-acted-on.
        heard = {m.sysid: {r.icao for r in m.traffic} for m in mons}
        ambiguous = heard[1] & heard[2]
        clear = threat_icaos - ambiguous
        assert clear and clear <= heard[1], (threat_icaos, ambiguous, heard)
        assert not clear & heard[2], clear & heard[2]
        # The descend action: the daemon sent vehicle 1 down while it was inside a volume
        # (how far depends on how long the random traffic kept it inside), and ArduCopter's
        # own altitude followed.
        drop_cmd = commanded_drop_m(f.records("step"), 1, UAV_UP_M - 3.0)
        assert drop_cmd > DESCENT_CMD_MIN_M, drop_cmd
        seen_drop = UAV_UP_M - min(low_alts)
        assert seen_drop > min(DESCENT_SEEN_M, FOLLOW_FRACTION * drop_cmd), (seen_drop, drop_cmd)
