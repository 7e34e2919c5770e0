"""Real ArduCopter SITL flown by the real daemon, judged on ArduCopter's own positions."""

from __future__ import annotations

import math
import re
import secrets
import subprocess
import time

import numpy as np

from tests.sitl import upload
from tests.sitl.autopilots import offset_home
from tests.sitl.common import (
    AP_HOME,
    ARRIVAL_M,
    DANGER_RADIUS_M,
    FLIGHT_TIMEOUT_S,
    TAKEOFF_ALT_M,
    daemon_block,
    fly_to_goals,
    homes,
    obstacle_clearance,
    origin_block,
    ring,
    separation_row,
)
from tests.sitl.flight import BIN, Flight, vehicle_block
from tests.sitl.judge import final_distance, polygon_clearance, waypoint_times

OBSTACLE_R_M = 10.0
HOLD_SETTLE_S = 11.0  # from 6 m/s: braked, back on the held point (measured ~10 s)
HOLD_WATCH_S = 18.0


def test_three_arducopters_cross_past_an_obstacle() -> None:
    starts = ring(3, 90.0)
    goals = [(-e, -n) for e, n in starts]
    with Flight("arducopter-crossing") as f:
        aps = [f.arducopter(i, h) for i, h in enumerate(homes(AP_HOME, starts))]
        mast = ('[[obstacle]]\nname = "mast"\ncenter = { east_m = 0.0, north_m = 0.0 }\n'
                f"danger_radius_m = {OBSTACLE_R_M}\n")
        x = fly_to_goals(f, aps, goals, AP_HOME, mast)
        clear = obstacle_clearance(x.tracks, (0.0, 0.0), OBSTACLE_R_M)
        f.report({"autopilot": "ArduCopter", **x.row, "clearance_m": round(clear, 1)})
        assert x.rc == 0, f.daemon_output()[-2000:]
        assert x.all_arrived, x.misses
        assert x.row["entries"] == 0 and x.row["min_separation_m"] > DANGER_RADIUS_M, x.row
        assert clear > 0.0, clear


def test_arducopter_mission_and_fence_from_the_autopilot_flown_in_order() -> None:
    # Each vehicle's three waypoints and the exclusion polygon are uploaded to ArduCopter with
    # pymavlink before the daemon connects; the daemon downloads both (mission = "autopilot",
    # fence = "autopilot") and flies the legs round the zone.
    starts = [(0.0, 0.0), (-60.0, 0.0)]
    missions = [[(0.0, 60.0), (100.0, 60.0), (100.0, 140.0)],
                [(-60.0, 60.0), (-60.0, 140.0), (20.0, 140.0)]]
    zone = [(45.0, 50.0), (55.0, 50.0), (55.0, 70.0), (45.0, 70.0)]
    with Flight("arducopter-mission-fence") as f:
        aps = [f.arducopter(i, h) for i, h in enumerate(homes(AP_HOME, starts))]
        for ap, wps in zip(aps, missions, strict=True):
            conn = upload.connect(f"tcp:127.0.0.1:{ap.serial0}")
            try:
                home = ap.home
                items = [upload.Item(upload.MAV_CMD_NAV_WAYPOINT, home[0], home[1], 0.0, frame=0)]
                for e, n in wps:
                    lat, lon, _ = offset_home(AP_HOME, e, n)
                    items.append(upload.Item(upload.MAV_CMD_NAV_WAYPOINT, lat, lon, TAKEOFF_ALT_M))
                upload.upload(conn, ap.sysid, items)
                fence = []
                for e, n in zone:
                    lat, lon, _ = offset_home(AP_HOME, e, n)
                    fence.append(upload.Item(upload.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION, lat,
                                             lon, params=(float(len(zone)), 0.0, 0.0, 0.0)))
                upload.upload(conn, ap.sysid, fence, mission_type=1)
            finally:
                conn.close()
        cfg = origin_block(AP_HOME) + daemon_block(f) + '[fence]\nsource = "autopilot"\n'
        for ap in aps:
            cfg += vehicle_block(ap.sysid, ap.daemon_link, mission='"autopilot"')
        f.start_daemon(cfg)
        for ap in aps:
            f.monitor(ap)
        rc = f.wait_daemon(FLIGHT_TIMEOUT_S)
        tracks = f.tracks(AP_HOME)
        passed = [waypoint_times(t.airborne(5.0), wps, ARRIVAL_M)
                  for t, wps in zip(tracks, missions, strict=True)]
        zone_clear = [polygon_clearance(t.airborne(5.0), zone) for t in tracks]
        sep = separation_row(tracks)
        in_order = [all(x is not None for x in p) for p in passed]
        f.report({"autopilot": "ArduCopter", "vehicles": len(aps), "arrived": sum(in_order), **sep,
                  "clearance_m": round(min(c for c, _ in zone_clear), 1)})
        changed = [e for e in f.events("mission") if "changed on the autopilot" in str(e["detail"])]
        assert rc == 0, f.daemon_output()[-2000:]
        assert not changed, changed[:3]
        assert [e["detail"] for e in f.events("fence")][:1] == [
            "kept from the autopilot: inclusion none, 1 exclusion zone(s) (4 items)"], f.events("fence")
        assert all(in_order), passed
        assert all(inside == 0 for _, inside in zone_clear), zone_clear
        assert sep["entries"] == 0, sep


STOPPED = re.compile(r"stopped: .*rejected (\d+) bad_crc (\d+) bad_sig (\d+)")


def test_signed_arducopter_flight_arrives_with_no_bad_signature() -> None:
    # The key is provisioned with SETUP_SIGNING over SERIAL0, as a ground station does; from
    # then on ArduCopter signs everything it sends and the daemon refuses anything unsigned.
    key = secrets.token_bytes(32)
    with Flight("arducopter-signed") as f:
        ap = f.arducopter(0, AP_HOME)
        conn = upload.connect(f"tcp:127.0.0.1:{ap.serial0}")
        try:
            upload.setup_signing(conn, ap.sysid, key)
        finally:
            conn.close()
        key_file = f.dir / "signing.key"
        key_file.write_text(key.hex(), encoding="utf-8")
        key_file.chmod(0o600)
        cfg = origin_block(AP_HOME) + daemon_block(f)
        cfg += vehicle_block(ap.sysid, ap.daemon_link, (120.0, 40.0, TAKEOFF_ALT_M),
                             signing_key_file=f'"{key_file}"', signing_required="true")
        f.start_daemon(cfg)
        m = f.monitor(ap, signing_key=key)
        rc = f.wait_daemon(FLIGHT_TIMEOUT_S)
        track = f.tracks(AP_HOME)[0]
        miss = final_distance(track, (120.0, 40.0))
        stopped = STOPPED.search(f.daemon_output())
        f.report({"autopilot": "ArduCopter", "vehicles": 1, "arrived": int(miss <= ARRIVAL_M),
                  "min_separation_m": None, "clearance_m": None, "entries": 0})
        assert rc == 0, f.daemon_output()[-2000:]
        assert stopped is not None, f.daemon_output()[-2000:]
        assert int(stopped.group(3)) == 0, stopped.group(0)  # bad_sig
        assert miss <= ARRIVAL_M, miss
        assert m.samples, "the signed monitor heard no position"
        assert m.signed > 100 and m.unsigned == 0, (m.signed, m.unsigned)  # ArduCopter signs all


def _control(f: Flight, *args: str) -> str:
    out = subprocess.run([str(BIN / "companion"), *args, "--config", str(f.dir / "companion.toml")],
                         capture_output=True, text=True, timeout=30, check=False)
    assert out.returncode == 0, out.stderr
    return out.stdout


def test_goto_and_hold_over_the_control_socket_on_a_flying_arducopter() -> None:
    goal, target = (300.0, 0.0), (40.0, 120.0)
    with Flight("arducopter-goto-hold") as f:
        ap = f.arducopter(0, AP_HOME)
        cfg = origin_block(AP_HOME) + daemon_block(f, exit_when_arrived="false")
        cfg += vehicle_block(ap.sysid, ap.daemon_link, (goal[0], goal[1], TAKEOFF_ALT_M))
        f.start_daemon(cfg)
        m = f.monitor(ap)
        f.wait_for(m, lambda m: bool(m.samples) and m.samples[-1].rel_alt_m > TAKEOFF_ALT_M - 3.0
                   and abs(m.samples[-1].vel_ned[1]) > 3.0, 150.0, "cruise towards the goal")
        _control(f, "goto", "--vehicle", str(ap.sysid), str(target[0]), str(target[1]),
                 str(TAKEOFF_ALT_M))
        f.wait_for(m, lambda m: final_distance(f.tracks(AP_HOME)[0], target) <= ARRIVAL_M, 90.0,
                   "arrival at the goto target")
        t_goto = time.time()
        _control(f, "goto", "--vehicle", str(ap.sysid), "-100", "120", str(TAKEOFF_ALT_M))
        f.wait_for(m, lambda m: abs(m.samples[-1].vel_ned[1]) > 4.0, 30.0, "cruise west")
        _control(f, "hold", "--vehicle", str(ap.sysid))
        t_hold = time.time()
        time.sleep(HOLD_WATCH_S)
        track = f.tracks(AP_HOME)[0]
        rc = f.stop_daemon()
        # Held where it was told: from cruise it brakes past the point and comes back to it.
        held = track.enu[track.t > t_hold + HOLD_SETTLE_S]
        speeds = [math.hypot(s.vel_ned[0], s.vel_ned[1]) for s in m.samples
                  if s.t > t_hold + HOLD_SETTLE_S]
        f.report({"autopilot": "ArduCopter", "vehicles": 1, "arrived": 1,
                  "min_separation_m": None, "clearance_m": None, "entries": 0})
        retasks = [e["detail"] for e in f.events("retask")]
        assert rc == 0, f.daemon_output()[-2000:]
        assert retasks[:2] == [f"goto [{target[0]}, {target[1]}, {TAKEOFF_ALT_M}]",
                               f"goto [-100.0, 120.0, {TAKEOFF_ALT_M}]"], retasks
        assert any(str(r).startswith("hold at") for r in retasks), retasks
        assert len(held) > 20 and max(speeds) < 0.5, max(speeds)  # hovering where it was held
        spread = np.ptp(held[:, :2], axis=0)
        assert float(np.hypot(*spread)) < 2.0, spread
        assert t_goto < t_hold
