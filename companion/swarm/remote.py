"""Send one command to a vehicle's MQTT command topic and wait for its answer (the client side).

``companion goto|route|hold|resume --mqtt`` uses it with the ``[swarm]`` broker settings of
``--config``: it subscribes to the vehicle's result and status topics, publishes the request
with a fresh ``id`` (QoS 1, not retained) and returns the answer carrying that id. No answer
within ``ANSWER_TIMEOUT_S`` is a ControlUnavailable naming the vehicle's presence as the
broker last had it (offline, never announced, or online: then check the ACL).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import secrets
from collections.abc import Mapping
from typing import Any

import aiomqtt

from companion.control import ControlUnavailable
from companion.swarm.client import CONNECT_TIMEOUT_S, STATUS_QOS
from companion.swarm.codec import OFFLINE, ONLINE, Topics
from companion.swarm.commands import COMMAND_QOS, RESULT_QOS, decode_result
from companion.swarm.security import BrokerSettings

ANSWER_TIMEOUT_S = 5.0  # from publishing the command to its answer
ID_BYTES = 8  # the command's id: 16 hex digits, fresh for each command


def _presence(last: bytes | None) -> str:
    if last == ONLINE:
        return "it is online: is this user allowed to command it (the broker's ACL)?"
    if last == OFFLINE:
        return "its daemon is offline"
    return "no daemon has announced it on this broker"


async def send_command(settings: BrokerSettings, topics: Topics, sysid: int,
                       req: Mapping[str, Any], timeout_s: float = ANSWER_TIMEOUT_S) -> dict[str, Any]:
    """Publish ``req`` on ``sysid``'s command topic; its answer (ControlUnavailable if none)."""
    ident = secrets.token_hex(ID_BYTES)
    payload = json.dumps({**req, "id": ident}, separators=(",", ":"), allow_nan=False).encode()
    where = f"broker {settings.host}:{settings.port}"
    client = aiomqtt.Client(
        settings.host, settings.port,
        username=settings.credentials.username, password=settings.credentials.password,
        identifier=f"companion-cmd-{ident}", protocol=aiomqtt.ProtocolVersion.V5,
        tls_context=settings.tls, timeout=CONNECT_TIMEOUT_S)
    try:
        async with asyncio.timeout(CONNECT_TIMEOUT_S):
            await client.__aenter__()
    except (aiomqtt.MqttError, TimeoutError) as exc:
        raise ControlUnavailable(f"{where}: {str(exc) or type(exc).__name__}") from None
    result, status = topics.result(sysid), topics.status(sysid)
    last: bytes | None = None
    try:
        await client.subscribe([(result, RESULT_QOS), (status, STATUS_QOS)])
        await client.publish(topics.command(sysid), payload, qos=COMMAND_QOS, retain=False)
        async with asyncio.timeout(timeout_s):
            async for m in client.messages:
                body = bytes(m.payload) if isinstance(m.payload, bytes | bytearray) else b""
                if m.topic.matches(status):
                    last = body
                    continue
                ans = decode_result(body, ident)
                if ans is not None:
                    return ans
    except TimeoutError:
        raise ControlUnavailable(f"no answer from vehicle {sysid} on {result} within "
                                 f"{timeout_s:g} s: {_presence(last)}") from None
    except aiomqtt.MqttError as exc:
        raise ControlUnavailable(f"{where}: {str(exc) or type(exc).__name__}") from None
    finally:
        with contextlib.suppress(aiomqtt.MqttError, TimeoutError):
            async with asyncio.timeout(CONNECT_TIMEOUT_S):
                await client.__aexit__(None, None, None)
    raise ControlUnavailable(f"{where}: connection closed before an answer")


def request_over_mqtt(settings: BrokerSettings, topics: Topics, sysid: int,
                      req: Mapping[str, Any], timeout_s: float = ANSWER_TIMEOUT_S) -> dict[str, Any]:
    """``send_command`` for a blocking caller (a client command)."""
    return asyncio.run(send_command(settings, topics, sysid, req, timeout_s))
