"""MAVLink 2 signing in the sans-IO core: signed out, unsigned / wrong key / replay refused."""

from __future__ import annotations

import logging
import os
import time
from pathlib import Path

import pytest

from benchmarks import fuzzgen as fg
from companion import mavlink as mc
from companion.errors import ConfigErrors
from companion.keys import load_signing_key

KEY = bytes(range(32))
OTHER = bytes(range(1, 33))


def ts(unix_s: float) -> int:
    return mc.signing_timestamp(unix_s)


def hb(key: bytes | None, t: int, sysid: int = 1, link_id: int = 3) -> bytes:
    return fg.frame_v2(0, fg.heartbeat_payload(4), sysid, 1, key=key, link_id=link_id,
                       timestamp=t)


def peer(required: bool = True) -> mc.MavlinkPeer:
    return mc.MavlinkPeer(signing=mc.Signing(KEY, required), now_unix_s=time.time())


def test_outgoing_is_signed_and_verifies_with_the_key() -> None:
    data = peer().heartbeat()
    assert data[2] & mc.IFLAG_SIGNED and len(data) == 10 + 9 + 2 + 13
    rx = fg.mavlink.MAVLink(None)
    rx.signing.secret_key = KEY
    assert rx.decode(bytearray(data)).get_type() == "HEARTBEAT"
    rx2 = fg.mavlink.MAVLink(None)
    rx2.signing.secret_key = OTHER
    with pytest.raises(fg.mavlink.MAVError):
        rx2.decode(bytearray(data))


def test_unsigned_wrong_key_and_replay_are_refused_by_reason() -> None:
    p = peer()
    now = ts(time.time())
    assert len(p.receive(hb(KEY, now))) == 1
    assert p.receive(hb(None, 0)) == []
    assert p.receive(hb(OTHER, now + 10)) == []
    assert p.receive(hb(KEY, now)) == []  # the same frame again: replay
    assert p.receive(hb(KEY, ts(time.time() - 120.0), link_id=9)) == []  # new stream, 2 min old
    c = p.counters
    assert c.signing == {"unsigned": 1, "wrong_key": 1, "replayed": 2}
    assert c.bad_signature == 4 and c.decoded == 1


def test_a_forged_far_future_frame_does_not_lock_out_the_genuine_sender() -> None:
    """pymavlink alone would record the forged timestamp and refuse everything after it."""
    p = peer()
    now = ts(time.time())
    assert p.receive(hb(OTHER, 2**48 - 1)) == []
    assert len(p.receive(hb(KEY, now))) == 1
    assert len(p.receive(hb(KEY, now + 1))) == 1


def test_not_required_accepts_unsigned_but_never_a_wrong_key() -> None:
    p = peer(required=False)
    assert len(p.receive(hb(None, 0))) == 1
    assert p.receive(hb(OTHER, ts(time.time()))) == []
    assert p.counters.signing == {"wrong_key": 1}


def test_key_file_mode_and_key_never_in_repr(tmp_path: Path,
                                             caplog: pytest.LogCaptureFixture) -> None:
    f = tmp_path / "key"
    f.write_bytes(KEY)
    os.chmod(f, 0o644)
    with pytest.raises(ConfigErrors) as e:
        load_signing_key(str(f), "c.toml", "vehicle[0].signing_key_file")
    line = e.value.errors[0].one_line()
    assert "0644" in line and "c.toml" in line and "vehicle[0].signing_key_file" in line
    os.chmod(f, 0o600)
    assert load_signing_key(str(f), "c.toml", "k") == KEY
    s = mc.Signing(KEY, True)
    with caplog.at_level(logging.DEBUG):
        logging.getLogger("t").info("signing %r %s", s, s)
    assert KEY.hex() not in caplog.text and repr(KEY) not in caplog.text
