"""Pure tier: vehicles are (link, system id): the same system id on two links is two vehicles."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion import mavlink as mc
from companion.config import parse_config
from companion.daemon import DaemonCore
from companion.fleet import Fleet

LAT0, LON0, ALT0 = -35.363261, 149.165230, 584.0
LINK_A, LINK_B = "udpin:127.0.0.1:14550", "udpin:127.0.0.1:14551"
PEER_A, PEER_B = ("127.0.0.1", 40001), ("127.0.0.1", 40002)


def config(tmp: Path) -> str:
    head = (f"[origin]\nlat_deg = {LAT0}\nlon_deg = {LON0}\nalt_m = {ALT0}\n"
            f'[daemon]\nstate_dir = "{tmp / "state"}"\n')
    # Both are system id 1; A flies east, B flies north.
    a = f'[[vehicle]]\nsystem_id = 1\nlink = "{LINK_A}"\ngoal = {{ east_m = 500.0, north_m = 0.0 }}\n'
    b = (f'[[vehicle]]\nsystem_id = 1\nlink = "{LINK_B}"\n'
         "goal = { east_m = 0.0, north_m = 500.0 }\n")
    return head + a + b


def telemetry(t: float, north_m: float) -> bytes:
    m = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    lat = int((LAT0 + north_m / 111_195.0) * 1e7)
    hb = m.heartbeat_encode(2, 3, 1 | 128, mc.COPTER_GUIDED, 4).pack(m)  # GUIDED, armed
    gp = m.global_position_int_encode(int(t * 1000), lat, int(LON0 * 1e7), int((ALT0 + 10) * 1000),
                                      10_000, 0, 0, 0, 0).pack(m)
    return bytes(hb + gp)


def setpoints(out: list[tuple[str, Any, bytes]]) -> dict[tuple[str, Any], list[Any]]:
    got: dict[tuple[str, Any], list[Any]] = {}
    for link, peer, data in out:
        parser = mavlink.MAVLink(None)
        for msg in parser.parse_buffer(data) or []:
            if msg.get_msgId() == mc.MSG_SET_POSITION_TARGET_LOCAL_NED:
                got.setdefault((link, peer), []).append(msg)
    return got


def test_same_sysid_on_two_links_is_planned_and_commanded_separately(tmp_path: Path) -> None:
    core = DaemonCore(parse_config(config(tmp_path), "f.toml"))
    assert sorted(core.fleet.vehicles) == [1, 257]
    t = 0.0
    for _ in range(3):
        core.receive(LINK_A, PEER_A, telemetry(t, 0.0), t)
        core.receive(LINK_B, PEER_B, telemetry(t, 300.0), t)  # 300 m apart: no interaction
        out = core.tick(t)
        t += 0.1
    snap = core.fleet.snapshot(t)
    assert sorted(snap.ids.tolist()) == [1, 257]  # both in the planner, with distinct ids
    got = setpoints(out)
    assert set(got) == {(LINK_A, PEER_A), (LINK_B, PEER_B)}  # each on its own link
    (a,), (b,) = got[(LINK_A, PEER_A)], got[(LINK_B, PEER_B)]
    assert a.target_system == b.target_system == 1
    assert a.vy > 0.5 and abs(a.vx) < 0.1  # A: east (NED y), accelerating
    assert b.vx > 0.5 and abs(b.vy) < 0.1  # B: north (NED x)
    assert "sysid 1 on udpin:127.0.0.1:14551" in core.fleet.label(257)
    core.close()
    saved = json.loads((tmp_path / "state" / "travelled.json").read_text())
    assert set(saved) == {f"1@{LINK_A}", f"1@{LINK_B}"}


def test_travelled_state_keyed_by_link_and_older_files_still_read(tmp_path: Path) -> None:
    cfg = parse_config(config(tmp_path), "f.toml")
    state = tmp_path / "state"
    state.mkdir()
    (state / "travelled.json").write_text(json.dumps({f"1@{LINK_B}": 42.0}))
    f = Fleet(cfg)
    f.load_travelled(str(state))
    assert f.travelled.tolist() == [0.0, 42.0]
    one = parse_config(config(tmp_path).split("[[vehicle]]")[0] + "[[vehicle]]"
                       + config(tmp_path).split("[[vehicle]]")[1], "f.toml")
    (state / "travelled.json").write_text(json.dumps({"1": 7.5}))  # a file from before links
    g = Fleet(one)
    g.load_travelled(str(state))
    assert g.travelled.tolist() == [7.5]


def test_event_from_the_right_link_only() -> None:
    cfg = parse_config(config(Path("/nonexistent")).replace('state_dir = "/nonexistent/state"', ""),
                       "f.toml")
    f = Fleet(cfg)
    hb = mc.Heartbeat(1, 1, 3, 2, 129, mc.COPTER_GUIDED, 4, True, "GUIDED")
    f.handle(hb, 0.0, LINK_B)
    assert f.vehicles[257].hb is hb and f.vehicles[1].hb is None
    f.handle(hb, 0.0, "udpin:127.0.0.1:9")  # a third link: not configured
    assert f.rejected["unknown_sysid"] == 1


def test_stub_link_hands_each_vehicle_only_its_frames() -> None:
    from sitl_stub.server import split_by_target

    p = mc.MavlinkPeer()
    s1 = p.velocity_setpoint(1, 1, 0, (1.0, 0.0, 0.0))
    s2 = p.velocity_setpoint(2, 1, 0, (2.0, 0.0, 0.0))
    s1b = p.velocity_setpoint(1, 1, 0, (3.0, 0.0, 0.0))
    assert split_by_target(s1 + s2 + s1b) == {1: [s1, s1b], 2: [s2]}
    assert split_by_target(p.heartbeat()) is None  # no target: every vehicle hears it
    assert split_by_target(s1 + p.command_long(0, 0, 511)) is None  # for all: everyone judges
    assert split_by_target(s1[:-3]) is None  # torn frame: the parsers judge it


def test_escape_targets_are_logged_by_the_names_a_reader_knows(tmp_path: Path) -> None:
    text = config(tmp_path) + ('[[obstacle]]\nname = "mast"\n'
                               "center = { east_m = 50.0, north_m = 50.0 }\ndanger_radius_m = 5.0\n")
    core = DaemonCore(parse_config(text))
    # The two own vehicles (system id 1 on two links), then a swarm neighbour.
    planned = np.array([1, 256 + 1, 7], dtype=np.int64)
    assert core._target_name(0, planned, 2) == "obstacle mast"
    assert core._target_name(-2 - 1, planned, 2) == f"sysid 1 on {LINK_B}"
    assert core._target_name(-2 - 2, planned, 2) == "swarm neighbour 7"
    assert core._target_name(-1, planned, 2) == "no target"
