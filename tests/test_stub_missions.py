"""Pure tier: the stub serves missions and fences (upload, download, clear, MISSION_CURRENT)."""

from __future__ import annotations

from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion import mavlink as mc
from companion.mission.protocol import (
    DownloadState,
    MissionDownload,
    RequestItem,
    RequestList,
    SendAck,
)
from sitl_stub.missions import UPLOAD_TIMEOUT_S, UPLOAD_TRIES
from sitl_stub.vehicle import Personality
from tests.stub_harness import FAST, Gcs, Harness

M = mavlink
LAT, LON = -353632610, 1491652300


def wp(seq: int, command: int = 16, p1: float = 0.0, p2: float = 0.0, dx: int = 0,
       alt: float = 20.0, mtype: int = 0, frame: int = 6) -> tuple[Any, ...]:
    return (1, 1, seq, frame, command, 0, 1, p1, p2, 0.0, 0.0, LAT + dx, LON + dx, alt, mtype)


def upload(h: Harness, g: Gcs, items: list[tuple[Any, ...]], mtype: int = 0,
           drop_first_request: bool = False) -> tuple[list[Any], int]:
    """Upload as a ground station does: answer every request; the requests seen and the ACK."""
    g.take()
    g.send(g.tx.mission_count_encode(1, 1, len(items), mtype))
    asked: list[Any] = []
    dropped = False
    for _ in range(200):
        reqs = g.take("MISSION_REQUEST") + g.take("MISSION_REQUEST_INT")
        acks = g.take("MISSION_ACK")
        if acks:
            return asked, int(acks[-1].type)
        for r in reqs:
            asked.append(r)
            if drop_first_request and not dropped:
                dropped = True  # as if the item were lost on the way
                continue
            g.send(g.tx.mission_item_int_encode(*items[r.seq]))
        h.run(0.1)
    raise AssertionError("no MISSION_ACK")


@pytest.mark.parametrize(("personality", "asks_with"), [
    (Personality.ARDUPILOT, "MISSION_REQUEST"), (Personality.PX4, "MISSION_REQUEST_INT")])
def test_upload_asks_per_personality_and_download_gives_the_items_back(
        personality: Personality, asks_with: str) -> None:
    h = Harness(stub=FAST, personality=personality)
    g = h.peer()
    items = [wp(0), wp(1, p1=5.0), wp(2, 178, 0.0, 3.0), wp(3, dx=1000)]
    asked, result = upload(h, g, items)
    assert result == M.MAV_MISSION_ACCEPTED
    assert [r.get_type() for r in asked] == [asks_with] * 4
    assert [r.seq for r in asked] == [0, 1, 2, 3]
    g.send(g.tx.mission_request_list_encode(1, 1, 0))
    (count,) = g.take("MISSION_COUNT")
    assert count.count == 4
    got = []
    for seq in range(4):
        # Both requests are served with MISSION_ITEM_INT.
        req = g.tx.mission_request_int_encode if seq % 2 else g.tx.mission_request_encode
        g.send(req(1, 1, seq, 0))
        (it,) = g.take("MISSION_ITEM_INT")
        got.append((it.seq, it.command, it.param1, it.param2, it.x, it.y, it.z))
    assert got == [(i[2], i[4], i[7], i[8], i[11], i[12], i[13]) for i in items]
    g.send(g.tx.mission_request_int_encode(1, 1, 4, 0))
    (nack,) = g.take("MISSION_ACK")
    assert nack.type == M.MAV_MISSION_INVALID_SEQUENCE


def test_a_lost_item_is_asked_for_again_and_a_silent_uploader_is_cancelled() -> None:
    h = Harness(stub=FAST)
    g = h.peer()
    asked, result = upload(h, g, [wp(0), wp(1)], drop_first_request=True)
    assert result == M.MAV_MISSION_ACCEPTED
    assert [r.seq for r in asked][:2] == [0, 0]  # asked again after UPLOAD_TIMEOUT_S
    g.send(g.tx.mission_count_encode(1, 1, 3, 0))
    h.run(UPLOAD_TIMEOUT_S * (UPLOAD_TRIES + 1))
    reqs = g.take("MISSION_REQUEST")
    assert len(reqs) == UPLOAD_TRIES and {r.seq for r in reqs} == {0}
    (ack,) = g.take("MISSION_ACK")
    assert ack.type == M.MAV_MISSION_OPERATION_CANCELLED
    assert len(h.vehicles[0].missions.plans[0]) == 2  # the old plan stays


def test_fence_items_are_kept_per_type_and_wrong_commands_refused() -> None:
    h = Harness(stub=FAST)
    g = h.peer()
    fence = [wp(k, 5001, 4.0, mtype=1, dx=k * 100) for k in range(4)] + [wp(4, 5004, 30.0, mtype=1)]
    assert upload(h, g, fence, mtype=1)[1] == M.MAV_MISSION_ACCEPTED
    assert upload(h, g, [wp(0, 16, mtype=1)], mtype=1)[1] == M.MAV_MISSION_UNSUPPORTED
    st = h.vehicles[0].missions
    assert len(st.plans[1]) == 5 and st.plans[0] == []
    g.send(g.tx.mission_clear_all_encode(1, 1, 1))
    assert g.take("MISSION_ACK")[0].type == M.MAV_MISSION_ACCEPTED and st.plans[1] == []


@pytest.mark.parametrize(("personality", "total"), [(Personality.ARDUPILOT, 2), (Personality.PX4, 3)])
def test_mission_current_carries_the_total(personality: Personality, total: int) -> None:
    # ArduPilot's item 0 is home and MISSION_CURRENT's total leaves it out (measured on
    # ArduCopter SITL: a 4-item download reports 3); PX4 has no home item.
    h = Harness(stub=FAST, personality=personality)
    g = h.peer()
    upload(h, g, [wp(0), wp(1), wp(2)])
    assert g.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 42, 200_000) == M.MAV_RESULT_ACCEPTED
    h.run(1.0)
    cur = g.take("MISSION_CURRENT")
    assert len(cur) >= 4 and {c.total for c in cur} == {total}


def _serve(h: Harness, g: Gcs, peer: mc.MavlinkPeer, reqs: list[Any]) -> None:
    for r in reqs:
        if isinstance(r, RequestList):
            data = peer.mission_request_list(1, 1, r.mission_type)
        elif isinstance(r, RequestItem):
            data = peer.mission_request_int(1, 1, r.seq, r.mission_type)
        else:
            assert isinstance(r, SendAck)
            data = peer.mission_ack(1, 1, r.result, r.mission_type)
        h.vehicles[0].receive_bytes(data, h.t, g.key)


@pytest.mark.parametrize("personality", [Personality.ARDUPILOT, Personality.PX4])
def test_the_daemons_download_core_reads_what_pymavlink_uploaded(personality: Personality) -> None:
    h = Harness(stub=FAST, personality=personality)
    up = h.peer("gcs")
    items = [wp(0), wp(1, p1=5.0), wp(2, 178, 0.0, 3.0), wp(3, dx=1000)]
    assert upload(h, up, items)[1] == M.MAV_MISSION_ACCEPTED
    d = h.peer("daemon", sysid=mc.DAEMON_SYSTEM_ID)
    peer = mc.MavlinkPeer()
    dl = MissionDownload(1, 1, 0)
    _serve(h, d, peer, dl.start(h.t))
    for _ in range(50):
        h.collect()
        raw = b"".join(m.get_msgbuf() for m in d.take())
        reqs = [r for ev in peer.receive(raw) for r in dl.receive(ev, h.t)]
        _serve(h, d, peer, reqs)
        if dl.state is DownloadState.DONE:
            break
    assert dl.state is DownloadState.DONE
    assert [(i.seq, i.command, i.params[0], i.params[1]) for i in dl.items] == \
        [(0, 16, 0.0, 0.0), (1, 16, 5.0, 0.0), (2, 178, 0.0, 3.0), (3, 16, 0.0, 0.0)]
    assert dl.items[3].lat_deg == pytest.approx((LAT + 1000) * 1e-7)
