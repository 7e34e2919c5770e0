"""Sans-IO mission download: literal frames in (whole and byte by byte), requests out."""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion import mavlink as mc
from companion.mission.protocol import (
    MAX_RESTARTS,
    MAX_TRIES,
    MISSION_ACCEPTED,
    MISSION_OPERATION_CANCELLED,
    REQUEST_TIMEOUT_S,
    DownloadState,
    MissionDownload,
    RequestItem,
    RequestList,
    SendAck,
)

# Frames from system 1, component 1, to the daemon (250, 191), as hex on the wire.
COUNT_3 = bytes.fromhex("fd0400000001012c00000300fabf281f")
COUNT_0 = bytes.fromhex("fd0400000101012c00000000fabf7557")
ITEM_0 = bytes.fromhex("fd250000020101490000000000000000000000000000000000009efeebeacccee858"
                       "0000a04100001000fabf0600017338")
ITEM_1 = bytes.fromhex("fd2500000301014900000000a0400000004000000000000000009efeebeadcf5e858"
                       "0000a04101001000fabf060001a4f1")
ITEM_2 = bytes.fromhex("fd250000040101490000000000000000404000000000000000000000000000000000"
                       "000000000200b200fabf060001b189")
NACK_DENIED = bytes.fromhex("fd0300000501012f0000fabf0e35ec")
CURRENT_TOTAL_4 = bytes.fromhex("fd0300000601012a00000000042a2d")


def other_system_item() -> bytes:
    """ITEM_1's content, sent by system 2."""
    enc = mavlink.MAVLink(None, srcSystem=2, srcComponent=1)
    return bytes(enc.mission_item_int_encode(250, 191, 1, 6, 16, 0, 1, 5.0, 2.0, 0, 0,
                                             -353632610, 1491662300, 20.0, 0).pack(enc))


class Wire:
    """The daemon's link core for one peer plus one download, fed literal bytes."""

    def __init__(self, split: bool) -> None:
        self.peer = mc.MavlinkPeer()
        self.dl = MissionDownload(1, 1, 0)
        self.split = split

    def feed(self, frame: bytes, now: float) -> list[object]:
        chunks = [frame[i:i + 1] for i in range(len(frame))] if self.split else [frame]
        out: list[object] = []
        for c in chunks:
            for ev in self.peer.receive(c):
                out += self.dl.receive(ev, now)
        return out


@pytest.fixture(params=[False, True], ids=["whole", "byte-by-byte"])
def wire(request: pytest.FixtureRequest) -> Wire:
    return Wire(bool(request.param))


def test_the_frames_decode_to_our_dataclasses() -> None:
    evs = mc.MavlinkPeer().receive(COUNT_3 + ITEM_1 + NACK_DENIED + CURRENT_TOTAL_4)
    assert evs[0] == mc.MissionCount(1, 1, 250, 3, 0)
    it = evs[1]
    assert isinstance(it, mc.MissionItem)
    assert (it.seq, it.frame, it.command, it.params) == (1, 6, 16, (5.0, 2.0, 0.0, 0.0))
    assert it.lat_deg == pytest.approx(-35.363261) and it.lon_deg == pytest.approx(149.16623)
    assert it.z_m == 20.0
    assert evs[2] == mc.MissionAck(1, 1, 250, 14, 0)
    assert evs[3] == mc.MissionCurrent(1, 1, 0, 4)


def test_a_whole_download(wire: Wire) -> None:
    dl = wire.dl
    assert dl.start(0.0) == [RequestList(0)]
    assert wire.feed(COUNT_3, 0.1) == [RequestItem(0, 0)]
    assert wire.feed(ITEM_0, 0.2) == [RequestItem(1, 0)]
    assert wire.feed(ITEM_1, 0.3) == [RequestItem(2, 0)]
    assert wire.feed(ITEM_2, 0.4) == [SendAck(MISSION_ACCEPTED, 0)]
    assert dl.state is DownloadState.DONE
    assert [i.command for i in dl.items] == [16, 16, 178]
    assert [i.seq for i in dl.take(0.5)] == [0, 1, 2]
    assert not dl.busy and dl.items == [] and dl.poll(9.0) == []


def test_a_lost_item_is_requested_again(wire: Wire) -> None:
    dl = wire.dl
    dl.start(0.0)
    wire.feed(COUNT_3, 0.1)
    wire.feed(ITEM_0, 0.2)  # ITEM_1 is lost on the way
    assert dl.poll(0.2 + REQUEST_TIMEOUT_S - 0.01) == []
    assert dl.poll(0.2 + REQUEST_TIMEOUT_S) == [RequestItem(1, 0)]
    assert wire.feed(ITEM_0, 2.0) == []  # a duplicate of the one before changes nothing
    assert dl.ignored["unrequested_item"] == 1
    assert wire.feed(ITEM_1, 2.1) == [RequestItem(2, 0)]
    assert wire.feed(ITEM_2, 2.2) == [SendAck(MISSION_ACCEPTED, 0)]
    assert [i.seq for i in dl.items] == [0, 1, 2]


def test_no_answer_fails_after_the_tries_with_a_cancel() -> None:
    dl = MissionDownload(1, 1, 0)
    dl.start(0.0)
    sent = 1
    t = 0.0
    out: list[RequestList | RequestItem | SendAck] = []
    while dl.busy:
        t += REQUEST_TIMEOUT_S
        out = dl.poll(t)
        sent += isinstance(out[0], RequestList) if out else 0
    assert sent == MAX_TRIES
    assert out == [SendAck(MISSION_OPERATION_CANCELLED, 0)]
    assert dl.state is DownloadState.FAILED
    assert dl.reason == f"no MISSION_COUNT after {MAX_TRIES} requests"


def test_a_count_of_zero_is_an_empty_plan(wire: Wire) -> None:
    wire.dl.start(0.0)
    assert wire.feed(COUNT_0, 0.1) == [SendAck(MISSION_ACCEPTED, 0)]
    assert wire.dl.state is DownloadState.DONE and wire.dl.items == []


def test_an_item_for_another_system_changes_nothing(wire: Wire) -> None:
    dl = wire.dl
    dl.start(0.0)
    wire.feed(COUNT_3, 0.1)
    wire.feed(ITEM_0, 0.2)
    assert wire.feed(other_system_item(), 0.3) == []
    assert dl.ignored["other_system"] == 1 and len(dl.items) == 1
    assert wire.feed(ITEM_1, 0.4) == [RequestItem(2, 0)]


def test_a_nack_fails_the_download_with_its_reason(wire: Wire) -> None:
    dl = wire.dl
    dl.start(0.0)
    wire.feed(COUNT_3, 0.1)
    assert wire.feed(NACK_DENIED, 0.2) == []
    assert dl.state is DownloadState.FAILED
    assert dl.reason == "refused by the autopilot: MAV_MISSION_DENIED"
    assert dl.poll(10.0) == []  # nothing more is asked


def test_a_mission_changed_during_download_starts_over(wire: Wire) -> None:
    dl = wire.dl
    dl.start(0.0)
    wire.feed(COUNT_3, 0.1)
    wire.feed(ITEM_0, 0.2)
    # MISSION_CURRENT says 4 items now: the caller (the daemon) tells the download.
    (cur,) = mc.MavlinkPeer().receive(CURRENT_TOTAL_4)
    assert isinstance(cur, mc.MissionCurrent) and cur.total != dl.count
    assert dl.changed(0.3) == [RequestList(0)]
    assert dl.state is DownloadState.LISTING and dl.items == []
    # A new count in the middle of the items restarts it too.
    assert wire.feed(COUNT_3, 0.4) == [RequestItem(0, 0)]
    assert wire.feed(COUNT_0, 0.5) == [RequestList(0)]
    assert dl.restarts == 2


def test_a_plan_that_keeps_changing_gives_up() -> None:
    dl = MissionDownload(1, 1, 0)
    dl.start(0.0)
    for k in range(MAX_RESTARTS):
        assert dl.changed(float(k)) == [RequestList(0)]
    assert dl.changed(9.0) == [SendAck(MISSION_OPERATION_CANCELLED, 0)]
    assert dl.state is DownloadState.FAILED and "changed" in dl.reason


def test_other_types_and_other_clients_are_ignored() -> None:
    dl = MissionDownload(1, 1, 1)  # a fence download
    dl.start(0.0)
    (ev,) = mc.MavlinkPeer().receive(COUNT_3)  # a mission count
    assert dl.receive(ev, 0.1) == [] and dl.ignored["other_type"] == 1
    enc = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    gcs_count = bytes(enc.mission_count_encode(255, 190, 5, 1).pack(enc))
    (ev,) = mc.MavlinkPeer().receive(gcs_count)
    assert dl.receive(ev, 0.2) == [] and dl.ignored["other_client"] == 1
    assert dl.state is DownloadState.LISTING


def test_hostile_mission_frames_are_counted_not_raised() -> None:
    enc = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    bad = [
        enc.mission_item_int_encode(250, 191, 0, 6, 16, 0, 1, 0, 0, 0, 0, 10**9, 0, 20.0, 0),
        enc.mission_item_int_encode(250, 191, 0, 6, 16, 0, 1, 0, 0, 0, 0, 0, 0, math.nan, 0),
        enc.mission_count_encode(250, 191, 60000, 0),
        enc.mission_count_encode(250, 191, 3, 7),
    ]
    peer = mc.MavlinkPeer()
    data = b""
    for m in bad:
        data += bytes(m.pack(enc))
        enc.seq += 1
    assert peer.receive(data) == []
    assert dict(peer.counters.rejected) == {
        "mission_item_latlon_range": 1, "mission_item_nonfinite": 1, "mission_count_range": 1,
        "mission_type_unknown": 1}
