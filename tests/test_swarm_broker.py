"""Against a real Mosquitto: TLS, passwords and the ACL refuse what they must; the client works.

The broker is started by the test (tests/mosquitto_fixture.py) on free loopback ports.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import ssl
import subprocess
import sys
import textwrap
import time
from collections.abc import AsyncIterator, Iterator, Mapping
from pathlib import Path
from typing import Any

import aiomqtt
import pytest

from companion.config import GeoPoint
from companion.control import ControlUnavailable
from companion.swarm.client import SwarmClient, backoff_s
from companion.swarm.codec import (
    OFFLINE,
    ONLINE,
    PresenceChange,
    Rejected,
    StateValidator,
    VehicleState,
    encode_state,
)
from companion.swarm.commands import CommandCore
from companion.swarm.remote import send_command
from companion.swarm.security import BrokerSettings, Credentials, tls_context
from tests.mosquitto_fixture import HOST, OPERATOR, TOPICS, Mosquitto, make_pki

BROKER_LOSS_NOTICED_S = 10.0  # a killed broker is seen as gone within this

pytestmark = pytest.mark.swarm

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def broker(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Mosquitto]:
    d = tmp_path_factory.mktemp("mqtt")
    with Mosquitto(d / "broker", make_pki(d / "pki"), debug_log=True) as b:
        yield b


def settings(b: Mosquitto, user: str, *, port: int | None = None, **kw: Any) -> BrokerSettings:
    ctx = tls_context(b.swarm_config(user, **kw), "test.toml")
    return BrokerSettings(HOST, port or b.port, Credentials(user, b.password(user)), ctx)


def raw_client(b: Mosquitto, user: str | None, password: str | None = None, **kw: Any) -> aiomqtt.Client:
    ctx = ssl.create_default_context(cafile=str(b.pki.ca_crt))
    port = kw.pop("port", b.port)
    args: dict[str, Any] = dict(username=user, tls_context=ctx, timeout=5,
                                protocol=aiomqtt.ProtocolVersion.V5)
    if user is not None:
        args["password"] = b.password(user) if password is None else password
    args.update(kw)
    return aiomqtt.Client(HOST, port, **args)


def state(sysid: int, seq: int, **kw: Any) -> VehicleState:
    base: dict[str, Any] = dict(
        sysid=sysid, utc_ms=int(time.time() * 1000), seq=seq, lat_deg=47.0, lon_deg=8.0,
        alt_m=520.0, vel_ned_mps=(1.0, 0.0, 0.0), travelled_m=10.0 * seq,
        goal=GeoPoint(47.001, 8.0, 520.0), status="flying")
    base.update(kw)
    return VehicleState(**base)


class Inbox:
    """Collects validated messages from a SwarmClient receiver."""

    def __init__(self) -> None:
        self.v = StateValidator(TOPICS, max_clock_skew_s=2.0, resync_after_s=2.0)
        self.items: list[VehicleState | PresenceChange | Rejected] = []
        self.changed = asyncio.Event()

    def __call__(self, topic: str, payload: bytes, now: float) -> None:
        self.items.append(self.v.check(topic, payload, now))
        self.changed.set()

    async def wait_for(self, pred: Any, timeout: float = 5.0) -> Any:
        async with asyncio.timeout(timeout):
            while True:
                for it in self.items:
                    if pred(it):
                        return it
                self.changed.clear()
                await self.changed.wait()


@pytest.fixture
async def listener(broker: Mosquitto) -> AsyncIterator[tuple[SwarmClient, Inbox]]:
    inbox = Inbox()
    async with SwarmClient(settings(broker, "vehicle5"), TOPICS, [5], inbox) as c:
        await asyncio.wait_for(c.wait_subscribed(), 5)
        yield c, inbox


async def test_state_round_trip_through_the_broker(broker: Mosquitto,
                                                   listener: tuple[SwarmClient, Inbox]) -> None:
    _, inbox = listener
    async with SwarmClient(settings(broker, "vehicle1"), TOPICS, [1], lambda *a: None) as pub:
        await inbox.wait_for(lambda m: m == PresenceChange(1, "online"))
        s = state(1, 1)
        assert pub.publish(s)
        got = await inbox.wait_for(lambda m: isinstance(m, VehicleState) and m.sysid == 1)
        assert got == s
    # A clean stop says offline itself (a clean DISCONNECT suppresses the will).
    await inbox.wait_for(lambda m: m == PresenceChange(1, "offline"))
    assert inbox.v.rejected == {}


async def test_client_without_credentials_or_with_a_wrong_password_is_refused(broker: Mosquitto) -> None:
    with pytest.raises(aiomqtt.MqttError, match=r"[Nn]ot authori[sz]ed|[Bb]ad user name or password"):
        async with raw_client(broker, None):
            pass
    with pytest.raises(aiomqtt.MqttError, match=r"[Nn]ot authori[sz]ed|[Bb]ad user name or password"):
        async with raw_client(broker, "vehicle1", password="wrong"):
            pass


async def test_plain_tcp_and_an_unknown_ca_are_refused(broker: Mosquitto, tmp_path: Path) -> None:
    with pytest.raises(aiomqtt.MqttError):
        async with aiomqtt.Client(HOST, broker.port, username="vehicle1",
                                  password=broker.password("vehicle1"), timeout=1.5):
            pass
    other = make_pki(tmp_path / "other")
    ctx = ssl.create_default_context(cafile=str(other.ca_crt))
    with pytest.raises(aiomqtt.MqttError, match=r"CERTIFICATE_VERIFY_FAILED|certificate verify failed"):
        async with raw_client(broker, "vehicle1", tls_context=ctx):
            pass


async def test_client_certificate_required_on_the_mtls_listener(broker: Mosquitto) -> None:
    with pytest.raises(aiomqtt.MqttError):
        # TLS 1.3 reports a missing client certificate after the handshake: the CONNACK
        # never comes, so a short timeout is the refusal.
        async with raw_client(broker, "vehicle1", port=broker.mtls_port, timeout=1.5):
            pass
    s = settings(broker, "vehicle1", port=broker.mtls_port,
                 cert_file=str(broker.pki.client_crt), key_file=str(broker.pki.client_key))
    async with aiomqtt.Client(HOST, broker.mtls_port, username="vehicle1",
                              password=broker.password("vehicle1"), tls_context=s.tls, timeout=5):
        pass


async def test_publishing_another_vehicles_topic_is_refused_by_the_broker(
        broker: Mosquitto, listener: tuple[SwarmClient, Inbox]) -> None:
    _, inbox = listener
    # Vehicle 6 never connects in this module: anything about it is forged by vehicle2.
    async with raw_client(broker, "vehicle2") as c:
        # QoS 1 so the broker has handled the forgeries before the legitimate message.
        await c.publish(TOPICS.state(6), encode_state(state(6, 1)), qos=1)
        await c.publish(TOPICS.status(6), ONLINE, qos=1, retain=True)
        await c.publish(TOPICS.state(2), encode_state(state(2, 1)), qos=1)
        await inbox.wait_for(lambda m: isinstance(m, VehicleState) and m.sysid == 2)
    assert not any(getattr(m, "sysid", None) == 6 for m in inbox.items)
    assert "Denied PUBLISH" in broker.log_text()


async def test_forged_sysid_on_own_topic_is_rejected_and_counted(
        broker: Mosquitto, listener: tuple[SwarmClient, Inbox]) -> None:
    _, inbox = listener
    async with raw_client(broker, "vehicle2") as c:
        # Allowed by the ACL (its own topic) but the payload claims to be vehicle 3.
        await c.publish(TOPICS.state(2), encode_state(state(3, 1)), qos=1)
    r = await inbox.wait_for(lambda m: isinstance(m, Rejected))
    assert r.reason == "sysid_mismatch"
    assert inbox.v.rejected["sysid_mismatch"] == 1


async def test_ground_user_may_read_but_not_write(broker: Mosquitto,
                                                  listener: tuple[SwarmClient, Inbox]) -> None:
    _, inbox = listener
    async with raw_client(broker, "ground") as c:
        await c.publish(TOPICS.state(4), encode_state(state(4, 1)), qos=1)
        await c.subscribe(TOPICS.all_states())
    await asyncio.sleep(0.3)
    assert not any(isinstance(m, VehicleState) and m.sysid == 4 for m in inbox.items)


KILLED_CLIENT = textwrap.dedent("""
    import asyncio, sys
    from companion.swarm.client import SwarmClient
    from companion.swarm.codec import Topics
    from companion.swarm.security import BrokerSettings, Credentials, tls_context
    from companion.config import SwarmConfig

    async def main() -> None:
        host, port, user, pw, ca = sys.argv[1:6]
        ctx = tls_context(SwarmConfig(tls=True, ca_file=ca), "x")
        s = BrokerSettings(host, int(port), Credentials(user, pw), ctx)
        async with SwarmClient(s, Topics("companion", "test"), [3], lambda *a: None) as c:
            await c.wait_subscribed()
            print("up", flush=True)
            await asyncio.sleep(60)
    asyncio.run(main())
""")


async def test_last_will_seen_as_offline_when_a_client_is_killed(
        broker: Mosquitto, listener: tuple[SwarmClient, Inbox]) -> None:
    _, inbox = listener
    proc = await asyncio.create_subprocess_exec(
        sys.executable, "-c", KILLED_CLIENT, HOST, str(broker.port), "vehicle3",
        broker.password("vehicle3"), str(broker.pki.ca_crt),
        stdout=subprocess.PIPE, cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)})
    try:
        assert proc.stdout is not None
        line = await asyncio.wait_for(proc.stdout.readline(), 15)
        assert line.strip() == b"up"
        await inbox.wait_for(lambda m: m == PresenceChange(3, "online"))
        n = len(inbox.items)
        proc.kill()
        await inbox.wait_for(lambda m: m == PresenceChange(3, "offline") and
                             inbox.items.index(m) >= n, timeout=10)
    finally:
        if proc.returncode is None:
            proc.kill()
        await proc.wait()
    # Retained: a late subscriber learns it too.
    async with raw_client(broker, "ground") as c:
        await c.subscribe(TOPICS.status(3))
        async with asyncio.timeout(5):
            async for m in c.messages:
                assert m.payload == OFFLINE and m.retain
                break


def test_backoff_is_capped_and_jittered() -> None:
    import random

    rng = random.Random(1)
    ds = [backoff_s(a, rng) for a in range(12)]
    assert 0.25 <= ds[0] <= 0.5
    assert all(2.5 <= d <= 5.0 for d in ds[5:])
    assert len({round(d, 6) for d in ds[5:]}) > 1


async def test_reconnects_after_the_broker_comes_back(tmp_path: Path) -> None:
    b = Mosquitto(tmp_path / "broker", make_pki(tmp_path / "pki"))
    b.start()
    try:
        inbox = Inbox()
        async with SwarmClient(settings(b, "vehicle5"), TOPICS, [5], inbox) as sub, \
                SwarmClient(settings(b, "vehicle1"), TOPICS, [1], lambda *a: None) as pub:
            await asyncio.wait_for(sub.wait_subscribed(), 5)
            await inbox.wait_for(lambda m: m == PresenceChange(1, "online"))
            b.kill()
            # The client notices the dead connection when its socket fails; under load that
            # can take longer than a fixed pause.
            async with asyncio.timeout(BROKER_LOSS_NOTICED_S):
                while pub.connected:  # noqa: ASYNC110 - the client has no "disconnected" event
                    await asyncio.sleep(0.05)
            assert not pub.publish(state(1, 1))
            b.start()
            await asyncio.wait_for(pub.wait_connected(), 10)
            await asyncio.wait_for(sub.wait_subscribed(), 5)
            assert pub.publish(state(1, 2))
            got = await inbox.wait_for(lambda m: isinstance(m, VehicleState) and m.seq == 2)
            assert got.sysid == 1
            assert pub.failures >= 1 and pub.connects >= 2 and pub.dropped == 1
    finally:
        b.stop()


# -- command and result topics ----------------------------------------------------------------


async def _received(c: aiomqtt.Client, within_s: float) -> list[tuple[str, bytes]]:
    """What ``c`` receives in the next ``within_s`` seconds."""
    got: list[tuple[str, bytes]] = []
    with contextlib.suppress(TimeoutError):
        async with asyncio.timeout(within_s):
            async for m in c.messages:
                got.append((m.topic.value, bytes(m.payload) if isinstance(m.payload, bytes) else b""))
    return got


async def test_vehicles_cannot_command_each_other_but_the_operator_can(broker: Mosquitto) -> None:
    denied_before = broker.log_text().count("Denied PUBLISH")
    async with raw_client(broker, "vehicle2") as v2, raw_client(broker, "vehicle1") as v1, \
            raw_client(broker, OPERATOR) as op:
        await v2.subscribe(TOPICS.command(2), qos=1)
        await v1.subscribe(TOPICS.command(2), qos=1)  # not its own: the broker delivers nothing
        await op.subscribe(TOPICS.all_results(), qos=1)
        # QoS 1 so the broker has handled each before the next.
        await v1.publish(TOPICS.command(2), b'{"command":"hold","id":"forged"}', qos=1)
        await v2.publish(TOPICS.command(2), b'{"command":"hold","id":"self"}', qos=1)
        await v1.publish(TOPICS.result(2), b'{"id":"x","ok":true,"result":"forged"}', qos=1)
        await op.publish(TOPICS.command(2), b'{"command":"hold","id":"op"}', qos=1)
        await v2.publish(TOPICS.result(2), b'{"id":"op","ok":true,"result":"held"}', qos=1)
        to_v2 = await _received(v2, 1.0)
        to_v1 = await _received(v1, 0.2)
        to_op = await _received(op, 0.2)
    assert to_v2 == [(TOPICS.command(2), b'{"command":"hold","id":"op"}')]
    assert to_v1 == []
    assert to_op == [(TOPICS.result(2), b'{"id":"op","ok":true,"result":"held"}')]
    # The three publishes the ACL denies: vehicle 1 and 2 on 2's command, 1 on 2's result.
    assert broker.log_text().count("Denied PUBLISH") - denied_before == 3


def commanded(core: CommandCore) -> Any:
    """A SwarmClient commander around ``core``."""
    def on_command(topic: str, payload: bytes, retained: bool, now: float) -> tuple[str, bytes] | None:
        r = core.receive(topic, payload, retained, now)
        return None if r is None else (r.topic, r.payload)
    return on_command


async def test_client_answers_its_own_vehicles_commands_through_the_broker(broker: Mosquitto) -> None:
    calls: list[dict[str, Any]] = []

    def hold(args: Mapping[str, Any]) -> str:
        calls.append(dict(args))
        return f"sysid {args['vehicle']}: holding"

    core = CommandCore(TOPICS, [4], {"hold": hold})
    bystander = CommandCore(TOPICS, [3], {"hold": hold})  # another daemon on the same broker
    ops = settings(broker, OPERATOR)
    # Left retained by mistake before the daemon starts: never delivered to it (retain
    # handling 2), so it cannot re-task the vehicle on a restart.
    async with raw_client(broker, OPERATOR) as op:
        await op.publish(TOPICS.command(4), b'{"command":"hold","id":"stale"}', qos=1, retain=True)
    try:
        async with SwarmClient(settings(broker, "vehicle4"), TOPICS, [4], lambda *a: None,
                               commander=commanded(core)) as c, \
                SwarmClient(settings(broker, "vehicle3"), TOPICS, [3], lambda *a: None,
                            commander=commanded(bystander)) as other:
            await asyncio.wait_for(c.wait_subscribed(), 5)
            await asyncio.wait_for(other.wait_subscribed(), 5)
            ans = await send_command(ops, TOPICS, 4, {"command": "hold"})
            assert ans == {"ok": True, "result": "sysid 4: holding"}
            ans = await send_command(ops, TOPICS, 4, {"command": "goto", "vehicle": 4})
            assert ans == {"ok": False, "error": "unknown command 'goto' (known: hold)"}
            ans = await send_command(ops, TOPICS, 4, {"command": "hold", "vehicle": 3})
            assert ans["ok"] is False and ans["error"].startswith("vehicle_mismatch: ")
            # Nobody flies vehicle 6: no answer, and the client says why.
            with pytest.raises(ControlUnavailable, match=r"no answer from vehicle 6 .* no daemon "
                               r"has announced it on this broker"):
                await send_command(ops, TOPICS, 6, {"command": "hold"}, timeout_s=0.5)
            assert c.results_sent == 3
            # Vehicle 4's commands never even reached the daemon of vehicle 3.
            assert other.commands == 0 and bystander.answered == 0
    finally:
        async with raw_client(broker, OPERATOR) as op:  # clear the retained command
            await op.publish(TOPICS.command(4), b"", qos=1, retain=True)
    assert calls == [{"vehicle": 4}]
    assert core.rejected == {"vehicle_mismatch": 1}
    # A vehicle's user is not an operator: its command is dropped by the broker.
    with pytest.raises(ControlUnavailable, match="its daemon is offline"):
        await send_command(settings(broker, "vehicle1"), TOPICS, 4, {"command": "hold"},
                           timeout_s=0.5)
