"""MQTT command topics, pure: topic names, payload refusals with literal bytes, the ACL text."""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.cli import main as cli_main
from companion.config import load_swarm_section
from companion.control import ControlCore, Refused, dispatch
from companion.errors import ConfigErrors
from companion.swarm.acl import acl_text
from companion.swarm.acl import main as acl_main
from companion.swarm.codec import PayloadRejected, Topics
from companion.swarm.commands import (
    DUPLICATE_WINDOW_S,
    MAX_COMMAND_BYTES,
    MAX_ID_CHARS,
    CommandCore,
    CommandRejected,
    decode_command,
    decode_result,
    encode_result,
)

T = Topics("companion", "alpha")
CMD1 = "companion/alpha/vehicle/1/command"


class Calls:
    """goto and hold handlers that record their arguments."""

    def __init__(self) -> None:
        self.args: list[dict[str, Any]] = []

    def goto(self, args: Mapping[str, Any]) -> str:
        self.args.append(dict(args))
        if args.get("east_m") == -300:
            raise Refused("refused: point 1 ([-300.0, 10.0]): inside an obstacle")
        return f"sysid {args['vehicle']}: goal [{args['east_m']}, 0.0, 20.0] (leg 1/1)"

    def hold(self, args: Mapping[str, Any]) -> str:
        self.args.append(dict(args))
        return "holding"


def core() -> tuple[CommandCore, Calls]:
    c = Calls()
    return CommandCore(T, [1, 2], {"goto": c.goto, "hold": c.hold}), c


def test_command_and_result_topics() -> None:
    assert T.command(7) == "companion/alpha/vehicle/7/command"
    assert T.result(7) == "companion/alpha/vehicle/7/result"
    assert T.all_commands() == "companion/alpha/vehicle/+/command"
    assert T.all_results() == "companion/alpha/vehicle/+/result"
    assert T.parse_command(CMD1) == 1
    assert T.parse_command("companion/alpha/vehicle/255/command") == 255


@pytest.mark.parametrize("topic", [
    "companion/alpha/vehicle/1/state",  # not a command topic
    "companion/alpha/vehicle/1/result",
    "companion/alpha/vehicle/01/command",  # not canonical decimal
    "companion/alpha/vehicle/256/command",
    "companion/alpha/vehicle/0/command",
    "companion/beta/vehicle/1/command",  # another swarm
    "companion/alpha/vehicle/1/command/x",
])
def test_bad_command_topics(topic: str) -> None:
    with pytest.raises(PayloadRejected) as e:
        T.parse_command(topic)
    assert e.value.reason == "bad_topic"


def test_state_topics_still_parse_and_command_is_not_a_state_topic() -> None:
    assert T.parse("companion/alpha/vehicle/3/state") == (3, "state")
    with pytest.raises(PayloadRejected):
        T.parse("companion/alpha/vehicle/3/command")


def test_decode_command_takes_the_vehicle_from_the_topic() -> None:
    req, ident = decode_command(b'{"command":"goto","east_m":1,"north_m":2,"up_m":3,"id":"a1"}', 4)
    assert req == {"command": "goto", "east_m": 1, "north_m": 2, "up_m": 3, "vehicle": 4}
    assert ident == "a1"
    req, ident = decode_command(b'{"command":"hold","vehicle":4}', 4)
    assert req == {"command": "hold", "vehicle": 4} and ident is None


@pytest.mark.parametrize(("payload", "reason"), [
    (b'{"command":"goto"', "not_json"),
    (b"\xff\xfe", "not_json"),
    (b'{"command":"goto","east_m":NaN}', "not_json"),
    (b'{"command":"goto","east_m":Infinity}', "not_json"),
    (b'["goto"]', "bad_schema"),
    (b'"goto"', "bad_schema"),
    (b'{"command":"hold","id":7}', "bad_id"),
    (b'{"command":"hold","id":""}', "bad_id"),
    (b'{"command":"hold","id":"' + b"x" * (MAX_ID_CHARS + 1) + b'"}', "bad_id"),
    (b'{"command":"hold","vehicle":2}', "vehicle_mismatch"),
    (b'{"command":"hold","vehicle":"1"}', "vehicle_mismatch"),
    (b'{"command":"hold","vehicle":true}', "vehicle_mismatch"),
    (b'{"command":"hold","pad":"' + b"x" * MAX_COMMAND_BYTES + b'"}', "too_large"),
])
def test_decode_command_refusals(payload: bytes, reason: str) -> None:
    with pytest.raises(CommandRejected) as e:
        decode_command(payload, 1)
    assert e.value.reason == reason


def test_good_command_answered_on_the_result_topic_with_its_id() -> None:
    c, calls = core()
    r = c.receive(CMD1, b'{"command":"goto","east_m":5,"id":"op-1"}', False, 10.0)
    assert r is not None and r.ok and r.reason is None and r.topic == "companion/alpha/vehicle/1/result"
    assert json.loads(r.payload) == {"id": "op-1", "ok": True,
                                     "result": "sysid 1: goal [5, 0.0, 20.0] (leg 1/1)"}
    assert calls.args == [{"east_m": 5, "vehicle": 1}]
    assert c.answered == 1 and not c.rejected


def test_handler_refusal_is_the_control_sockets_answer() -> None:
    c, calls = core()
    line = b'{"command":"goto","east_m":-300,"vehicle":1}'
    r = c.receive(CMD1, line, False, 0.0)
    assert r is not None and not r.ok and r.reason is None
    assert json.loads(r.payload) == ControlCore({"goto": calls.goto}).answer(line) == {
        "ok": False, "error": "refused: point 1 ([-300.0, 10.0]): inside an obstacle"}


def test_unknown_command_refused_with_the_known_ones() -> None:
    c, _ = core()
    r = c.receive(CMD1, b'{"command":"status","id":"s"}', False, 0.0)
    assert r is not None and json.loads(r.payload) == {
        "id": "s", "ok": False, "error": "unknown command 'status' (known: goto, hold)"}


@pytest.mark.parametrize(("payload", "reason"), [
    (b"goto 1 2 3", "not_json"),
    (b"[1]", "bad_schema"),
    (b'{"command":"hold","vehicle":2,"id":"m"}', "vehicle_mismatch"),
])
def test_malformed_payloads_are_counted_answered_and_change_nothing(payload: bytes,
                                                                    reason: str) -> None:
    c, calls = core()
    r = c.receive(CMD1, payload, False, 0.0)
    assert r is not None and not r.ok and r.reason == reason
    ans = json.loads(r.payload)
    assert ans["ok"] is False and ans["error"].startswith(f"{reason}: ")
    assert c.rejected == {reason: 1} and calls.args == []


def test_retained_command_is_not_carried_out() -> None:
    c, calls = core()
    r = c.receive(CMD1, b'{"command":"hold","id":"old"}', True, 0.0)
    assert r is not None and r.reason == "retained" and not r.ok
    assert json.loads(r.payload)["id"] == "old"
    assert calls.args == [] and c.rejected == {"retained": 1}


def test_other_vehicles_empty_payloads_and_bad_topics_are_ignored() -> None:
    c, calls = core()
    assert c.receive("companion/alpha/vehicle/3/command", b'{"command":"hold"}', False, 0.0) is None
    assert c.receive(CMD1, b"", False, 0.0) is None  # what clearing a retained message sends
    assert c.receive("companion/alpha/vehicle/1/state", b'{"command":"hold"}', False, 0.0) is None
    assert c.rejected == {"not_ours": 1, "empty": 1, "bad_topic": 1}
    assert c.answered == 0 and calls.args == []
    assert c.summary() == "commands answered 0, refused: bad_topic 1, empty 1, not_ours 1"


def test_a_repeated_id_is_answered_again_not_carried_out_twice() -> None:
    c, calls = core()
    msg = b'{"command":"hold","id":"h1"}'
    first = c.receive(CMD1, msg, False, 0.0)
    again = c.receive(CMD1, msg, False, 1.0)
    assert first is not None and again is not None and again.duplicate
    assert again.payload == first.payload and len(calls.args) == 1 and c.duplicates == 1
    # The same id for another vehicle is another command; after the window, it runs again.
    c.receive("companion/alpha/vehicle/2/command", msg, False, 2.0)
    c.receive(CMD1, msg, False, 2.0 + DUPLICATE_WINDOW_S + 1.0)
    assert [a["vehicle"] for a in calls.args] == [1, 2, 1]
    # Without an id nothing is remembered.
    c.receive(CMD1, b'{"command":"hold"}', False, 100.0)
    c.receive(CMD1, b'{"command":"hold"}', False, 100.0)
    assert len(calls.args) == 5


def test_one_dispatch_for_socket_and_mqtt() -> None:
    c = Calls()
    handlers = {"goto": c.goto, "hold": c.hold}
    for req in ({"command": "hold", "vehicle": 1}, {"command": "nope"}, {"x": 1}, [1]):
        line = json.dumps(req).encode()
        assert ControlCore(handlers).answer(line) == dispatch(handlers, req)


def test_encode_and_decode_result() -> None:
    p = encode_result({"ok": True, "result": "done"}, "abc")
    assert p == b'{"id":"abc","ok":true,"result":"done"}'
    assert decode_result(p, "abc") == {"ok": True, "result": "done"}
    assert decode_result(p, "other") is None
    assert decode_result(b"not json", "abc") is None
    assert decode_result(b'{"id":"abc"}', "abc") is None
    assert encode_result({"ok": False, "error": "x"}, None) == b'{"ok":false,"error":"x"}'
    bad = json.loads(encode_result({"ok": True, "result": float("nan")}, "n"))
    assert bad["id"] == "n" and bad["ok"] is False and "not JSON" in bad["error"]


# -- ACL text -------------------------------------------------------------------------------


def test_acl_vehicle_reads_own_command_writes_own_result_operator_commands_all() -> None:
    text = acl_text(T, {"vehicle1": [1], "vehicle2": [2], "ground": []}, ["ops"])
    blocks = {b.splitlines()[0]: b.splitlines()[1:] for b in text.split("\n\n")[1:]}
    assert blocks["user vehicle1"] == [
        "topic read companion/alpha/vehicle/+/state",
        "topic read companion/alpha/cell/+/+/+/state",
        "topic read companion/alpha/vehicle/+/status",
        "topic write companion/alpha/vehicle/1/state",
        "topic write companion/alpha/cell/+/+/1/state",
        "topic write companion/alpha/vehicle/1/status",
        "topic read companion/alpha/vehicle/1/command",
        "topic write companion/alpha/vehicle/1/result",
    ]
    assert blocks["user ground"] == ["topic read companion/alpha/vehicle/+/state",
                                     "topic read companion/alpha/cell/+/+/+/state",
                                     "topic read companion/alpha/vehicle/+/status"]
    assert blocks["user ops"] == [
        "topic read companion/alpha/vehicle/+/state",
        "topic read companion/alpha/cell/+/+/+/state",
        "topic read companion/alpha/vehicle/+/status",
        "topic write companion/alpha/vehicle/+/command",
        "topic read companion/alpha/vehicle/+/result",
    ]
    # No vehicle may write a command topic or another's result topic.
    for user in ("vehicle1", "vehicle2", "ground"):
        assert not any("command" in ln and "write" in ln for ln in blocks[f"user {user}"])
    assert "companion/alpha/vehicle/2/result" not in "\n".join(blocks["user vehicle1"])


def test_acl_refuses_bad_and_repeated_names() -> None:
    with pytest.raises(ValueError, match="bad MQTT user"):
        acl_text(T, {}, ["a b"])
    with pytest.raises(ValueError, match="listed twice"):
        acl_text(T, {"ops": [1]}, ["ops"])
    with pytest.raises(ValueError, match="listed twice"):
        acl_text(T, {}, ["ops", "ops"])


def test_acl_command_line(capsys: pytest.CaptureFixture[str]) -> None:
    assert acl_main(["--swarm", "alpha", "vehicle1=1", "--operator", "ops"]) == 0
    assert capsys.readouterr().out == acl_text(T, {"vehicle1": [1]}, ["ops"])
    with pytest.raises(SystemExit):
        acl_main(["--swarm", "alpha"])


def test_example_acl_is_what_the_generator_prints() -> None:
    example = Path(__file__).resolve().parents[1] / "config" / "mosquitto" / "acl"
    assert example.read_text() == acl_text(
        Topics("companion", "default"),
        {"vehicle1": [1], "vehicle2": [2], "vehicle3": [3], "ground": []}, ["operator"])


# -- the client command's side ----------------------------------------------------------------


def test_swarm_section_alone_is_enough_for_a_client(tmp_path: Path) -> None:
    p = tmp_path / "ground.toml"
    p.write_text('[swarm]\nbroker_host = "10.0.0.1"\nswarm_name = "alpha"\n')
    s = load_swarm_section(p)
    assert (s.broker_host, s.broker_port, s.swarm_name, s.tls) == ("10.0.0.1", 8883, "alpha", True)
    p.write_text('[daemon]\nauto_takeoff = true\n')
    with pytest.raises(ConfigErrors, match="a \\[swarm\\] section"):
        load_swarm_section(p)
    p.write_text('[swarm]\nbroker_port = "x"\nbrokr_host = "a"\n')
    with pytest.raises(ConfigErrors) as e:
        load_swarm_section(p)
    assert {x.key for x in e.value.errors} == {"swarm.broker_port", "swarm.brokr_host"}


@pytest.mark.parametrize(("argv", "message"), [
    (["hold", "--mqtt", "--vehicle", "1"], "--mqtt needs --config FILE with a [swarm] section"),
    (["resume", "--mqtt", "--config", "{cfg}"], "--mqtt needs --vehicle SYSID"),
    (["hold", "--mqtt", "--config", "{cfg}", "--vehicle", "256"], "a system id is 1 to 255"),
    (["hold", "--mqtt", "--config", "{cfg}", "--vehicle", "1"],
     "swarm.credentials_file: is required in swarm mode"),
])
def test_mqtt_client_command_mistakes_are_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                   argv: list[str], message: str) -> None:
    cfg = tmp_path / "ground.toml"
    cfg.write_text('[swarm]\nbroker_host = "127.0.0.1"\ntls = false\n')
    rc = cli_main([a.replace("{cfg}", str(cfg)) for a in argv])
    err = capsys.readouterr().err
    assert rc in (1, 78) and message in err and err.count("\n") == 1, err


JSON = st.recursive(st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False)
                    | st.text(max_size=20),
                    lambda kids: st.lists(kids, max_size=4)
                    | st.dictionaries(st.text(max_size=8), kids, max_size=4), max_leaves=12)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=200) | JSON.map(lambda v: json.dumps(v).encode())
       | st.dictionaries(st.sampled_from(["command", "id", "vehicle", "east_m", "x"]),
                         JSON | st.sampled_from(["goto", "hold"]), max_size=5)
       .map(lambda v: json.dumps(v).encode()),
       st.booleans())
def test_any_payload_gets_one_json_answer_or_none(payload: bytes, retained: bool) -> None:
    c, _ = core()
    r = c.receive(CMD1, payload, retained, 0.0)
    if r is None:
        assert payload == b""
        return
    ans = json.loads(r.payload)
    assert isinstance(ans, dict) and isinstance(ans["ok"], bool)
    assert ("result" in ans) if ans["ok"] else isinstance(ans["error"], str)
    assert sum(c.rejected.values()) + (r.reason is None) == 1
