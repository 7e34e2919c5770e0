"""Real ArduCopter SITL flown by the real daemon, judged on ArduCopter's own positions."""

from __future__ import annotations

from tests.sitl import upload
from tests.sitl.autopilots import offset_home
from tests.sitl.common import (
    AP_HOME,
    ARRIVAL_M,
    DANGER_RADIUS_M,
    FLIGHT_TIMEOUT_S,
    TAKEOFF_ALT_M,
    daemon_block,
    homes,
    obstacle_clearance,
    origin_block,
    ring,
    separation_row,
)
from tests.sitl.flight import Flight, vehicle_block
from tests.sitl.judge import final_distance, polygon_clearance, waypoint_times

OBSTACLE_R_M = 10.0


def test_three_arducopters_cross_past_an_obstacle() -> None:
    starts = ring(3, 90.0)
    goals = [(-e, -n) for e, n in starts]
    with Flight("arducopter-crossing") as f:
        aps = [f.arducopter(i, h) for i, h in enumerate(homes(AP_HOME, starts))]
        cfg = origin_block(AP_HOME) + daemon_block(f)
        cfg += "[[obstacle]]\nname = \"mast\"\ncenter = { east_m = 0.0, north_m = 0.0 }\n"
        cfg += f"danger_radius_m = {OBSTACLE_R_M}\n"
        for ap, g in zip(aps, goals, strict=True):
            cfg += vehicle_block(ap.sysid, ap.daemon_link, (g[0], g[1], TAKEOFF_ALT_M))
        f.start_daemon(cfg)
        for ap in aps:
            f.monitor(ap)
        rc = f.wait_daemon(FLIGHT_TIMEOUT_S)
        tracks = f.tracks(AP_HOME)
        sep = separation_row(tracks)
        clear = obstacle_clearance(tracks, (0.0, 0.0), OBSTACLE_R_M)
        misses = [final_distance(t, g) for t, g in zip(tracks, goals, strict=True)]
        f.report({"autopilot": "ArduCopter", "vehicles": 3,
                  "arrived": sum(m <= ARRIVAL_M for m in misses), **sep,
                  "clearance_m": round(clear, 1)})
        assert rc == 0, f.daemon_output()[-2000:]
        assert all(m <= ARRIVAL_M for m in misses), misses
        assert sep["entries"] == 0 and sep["min_separation_m"] > DANGER_RADIUS_M, sep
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
