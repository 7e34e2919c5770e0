"""The asyncio edge of swarm mode: moves state bytes to and from the broker and keeps time.

One MQTT connection per own vehicle, because MQTT allows one last will per connection and
each vehicle's ``status`` topic needs its own "offline" will; the first one also subscribes.
A lost broker is retried for ever with capped, jittered exponential backoff; while it is
away states are dropped, not queued (an old state is worse than none). With a ``commander``
the first connection also subscribes to the own vehicles' command topics and publishes what
the commander answers on their result topics (companion.swarm.commands). With a ``CellView``
(spatial sharding) states go to their cell's topic and the first connection subscribes
to the cells around the own vehicles, following them (``follow``): new cells first, and
only once the broker has acknowledged them are the old ones unsubscribed.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import random
import socket
import time
from collections.abc import Callable, Sequence
from types import TracebackType

import aiomqtt
from paho.mqtt.subscribeoptions import SubscribeOptions

from companion.swarm.cells import Cell, CellView
from companion.swarm.codec import OFFLINE, ONLINE, Topics, VehicleState, encode_state
from companion.swarm.commands import COMMAND_QOS, RESULT_QOS
from companion.swarm.security import BrokerSettings

log = logging.getLogger("companion.swarm")

RECONNECT_BASE_S = 0.5  # first retry after 0.25-0.5 s
RECONNECT_CAP_S = 5.0  # never wait longer than this between attempts (a radio link comes back)
CONNECT_TIMEOUT_S = 5.0  # TCP + TLS + CONNACK
KEEPALIVE_S = 5  # the broker notices a silent companion (and sends its will) after 1.5x this
OFFLINE_PUBLISH_TIMEOUT_S = 1.0  # on a clean stop, time given to the retained "offline"
STOP_TIMEOUT_S = 2.0
STATE_QOS = 0  # at the planner rate the next state replaces a lost one
STATUS_QOS = 1  # presence is retained and must arrive
MAX_PENDING_RESULTS = 64  # command answers waiting to be published; more are dropped (counted)
CELL_RETRY_S = 5.0  # after the broker refused a cell subscription (ACL), wait this long to retry
# Retain handling 2: the broker sends no retained message when we subscribe to the command
# topics, so a command left retained by mistake cannot re-task a vehicle on every restart.
COMMAND_SUBSCRIBE_OPTIONS = SubscribeOptions(qos=COMMAND_QOS, retainHandling=2)

# States are small and periodic: send each at once rather than let Nagle hold it ~40 ms.
SOCKET_OPTIONS = ((socket.IPPROTO_TCP, socket.TCP_NODELAY, 1),)

Receiver = Callable[[str, bytes, float], None]  # topic, payload, receive time (UTC s)
# topic, payload, delivered as retained, receive time (UTC s) -> (topic, payload) to publish
Commander = Callable[[str, bytes, bool, float], tuple[str, bytes] | None]


def backoff_s(attempt: int, rng: random.Random) -> float:
    """Delay before reconnect ``attempt`` (0-based): half fixed, half jitter, capped."""
    ceiling = min(RECONNECT_CAP_S, RECONNECT_BASE_S * (2.0 ** min(attempt, 30)))
    # Equal jitter: never a zero wait (no hammering), yet daemons that lost the broker
    # together do not all come back in the same millisecond.
    return ceiling / 2.0 + rng.uniform(0.0, ceiling / 2.0)


class SwarmClient:
    """Publish own vehicles' states, deliver everyone's messages to ``receiver``.

    Run it with ``async with SwarmClient(...)`` (it owns its TaskGroup) or by awaiting
    ``run()`` as a named task in the caller's TaskGroup (cancel it to stop).
    """

    def __init__(
        self,
        settings: BrokerSettings,
        topics: Topics,
        own_ids: Sequence[int],
        receiver: Receiver,
        *,
        commander: Commander | None = None,
        cells: CellView | None = None,
        rng: random.Random | None = None,
        clock: Callable[[], float] = time.time,
    ) -> None:
        if not own_ids:
            raise ValueError("a swarm client needs at least one own system id")
        self.settings = settings
        self.topics = topics
        self.own_ids = tuple(own_ids)
        self.receiver = receiver
        self.commander = commander
        self.cells = cells
        self.rng = rng or random.Random()
        self.clock = clock
        self._latest: dict[int, tuple[str, bytes]] = {}
        self._own_en: list[tuple[float, float]] = []
        self._moved = asyncio.Event()
        self._results: asyncio.Queue[tuple[str, bytes]] = asyncio.Queue(MAX_PENDING_RESULTS)
        self._wake = {sysid: asyncio.Event() for sysid in self.own_ids}
        self._connected: dict[int, bool] = dict.fromkeys(self.own_ids, False)
        self._subscribed = asyncio.Event()
        self._up = asyncio.Event()
        self._stopping = asyncio.Event()
        self._tg: asyncio.TaskGroup | None = None
        self._main: asyncio.Task[None] | None = None
        self.published = 0
        self.dropped = 0
        self.received = 0
        self.connects = 0
        self.failures = 0
        self.commands = 0
        self.results_sent = 0
        self.results_dropped = 0
        self.cell_refusals = 0

    # -- API ----------------------------------------------------------------------------------

    @property
    def connected(self) -> bool:
        """True while every own vehicle's connection is up."""
        return all(self._connected.values())

    async def wait_connected(self) -> None:
        """Return once every own vehicle's connection is up."""
        await self._up.wait()

    async def wait_subscribed(self) -> None:
        """Return once the receiving connection has subscribed (after a reconnect too)."""
        await self._subscribed.wait()

    def publish(self, s: VehicleState, cell: Cell | None = None) -> bool:
        """Queue the latest state of an own vehicle (replacing an unsent one); False if dropped.

        With cells on, ``cell`` is the cell the state's position is in (its topic).
        """
        if s.sysid not in self._wake:
            raise ValueError(f"sysid {s.sysid} is not one of ours {self.own_ids}")
        if (cell is None) != (self.cells is None):
            raise ValueError("a cell is required with cells on, and refused without")
        if not self._connected[s.sysid]:
            self.dropped += 1
            return False
        topic = self.topics.state(s.sysid) if cell is None else self.topics.cell_state(cell, s.sysid)
        self._latest[s.sysid] = (topic, encode_state(s))
        self._wake[s.sysid].set()
        return True

    def follow(self, own_en: Sequence[tuple[float, float]]) -> None:
        """The own vehicles' latest (east, north): the cell subscriptions follow them."""
        self._own_en = list(own_en)
        if self.cells is not None and self.cells.plan(self._own_en):
            self._moved.set()

    async def run(self) -> None:
        """Keep one connection per own vehicle up until cancelled (or stop() is called)."""
        async with asyncio.TaskGroup() as tg:
            for i, sysid in enumerate(self.own_ids):
                tg.create_task(self._connection(sysid, subscribe=i == 0), name=f"mqtt {sysid}")

    def stop(self) -> None:
        """Ask every connection to publish "offline" and disconnect cleanly."""
        self._stopping.set()
        for ev in self._wake.values():
            ev.set()

    async def __aenter__(self) -> SwarmClient:
        self._tg = asyncio.TaskGroup()
        await self._tg.__aenter__()
        self._main = self._tg.create_task(self.run(), name="swarm client")
        return self

    async def __aexit__(
        self, et: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None
    ) -> None:
        assert self._tg is not None and self._main is not None
        self.stop()
        try:
            async with asyncio.timeout(STOP_TIMEOUT_S):
                await asyncio.shield(self._main)
        except TimeoutError:
            self._main.cancel()
        finally:
            # The body's own exception propagates unwrapped; only task errors form a group.
            await self._tg.__aexit__(None, None, None)

    # -- connections --------------------------------------------------------------------------

    async def _connection(self, sysid: int, *, subscribe: bool) -> None:
        attempt = 0
        status = self.topics.status(sysid)
        while not self._stopping.is_set():
            lost: str | None = None
            try:
                async with asyncio.timeout(CONNECT_TIMEOUT_S):
                    client = self._client(sysid, status)
                    await client.__aenter__()
            except (aiomqtt.MqttError, TimeoutError) as exc:
                lost = f"connect failed: {_describe(exc)}"
            else:
                try:
                    attempt = 0
                    self.connects += 1
                    lost = await self._session(client, sysid, status, subscribe)
                finally:
                    self._set_connected(sysid, False)
                    if subscribe:
                        self._subscribed.clear()
                        if self.cells is not None:
                            self.cells.reset()  # a new session subscribes afresh
                    with contextlib.suppress(aiomqtt.MqttError, TimeoutError):
                        async with asyncio.timeout(OFFLINE_PUBLISH_TIMEOUT_S):
                            await client.__aexit__(None, None, None)
            if lost is None:
                return
            self.failures += 1
            delay = backoff_s(attempt, self.rng)
            attempt += 1
            log.warning("sysid %d: broker %s:%d %s; retry in %.1f s", sysid, self.settings.host,
                        self.settings.port, lost, delay)
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(delay):
                    await self._stopping.wait()

    def _set_connected(self, sysid: int, up: bool) -> None:
        self._connected[sysid] = up
        if self.connected:
            self._up.set()
        else:
            self._up.clear()

    def _client(self, sysid: int, status: str) -> aiomqtt.Client:
        s = self.settings
        ident = f"companion-{self.topics.prefix}-{self.topics.swarm}-{sysid}".replace("/", "-")
        return aiomqtt.Client(
            s.host, s.port,
            username=s.credentials.username, password=s.credentials.password,
            identifier=ident,
            protocol=aiomqtt.ProtocolVersion.V5,
            will=aiomqtt.Will(status, OFFLINE, qos=STATUS_QOS, retain=True),
            tls_context=s.tls,
            keepalive=KEEPALIVE_S,
            socket_options=SOCKET_OPTIONS,
            timeout=CONNECT_TIMEOUT_S,
            logger=logging.getLogger("companion.swarm.mqtt"),
        )

    async def _session(self, client: aiomqtt.Client, sysid: int, status: str,
                       subscribe: bool) -> str | None:
        """One connected period; returns why it ended (None: a clean stop)."""
        lost: str | None = None
        try:
            self._set_connected(sysid, True)  # publish() may queue from now on
            await client.publish(status, ONLINE, qos=STATUS_QOS, retain=True)
            if subscribe:
                await client.subscribe(
                    [(self.topics.all_statuses(), STATUS_QOS)] if self.cells is not None else
                    [(self.topics.all_states(), STATE_QOS), (self.topics.all_statuses(), STATUS_QOS)])
                if self.commander is not None:  # own vehicles' only: the ACL allows no more
                    await client.subscribe([(self.topics.command(i), COMMAND_SUBSCRIBE_OPTIONS)
                                            for i in self.own_ids])
                self._subscribed.set()
            log.info("sysid %d: connected to broker %s:%d", sysid, self.settings.host,
                     self.settings.port)
            async with asyncio.TaskGroup() as tg:
                side = [tg.create_task(self._inbound(client), name=f"mqtt {sysid} in"),
                        tg.create_task(self._publish_results(client), name=f"mqtt {sysid} results"),
                        ] if subscribe else []
                if subscribe and self.cells is not None:
                    side.append(tg.create_task(self._follow_cells(client, self.cells),
                                               name=f"mqtt {sysid} cells"))
                await self._outbound(client, sysid)
                for task in side:
                    task.cancel()
        except aiomqtt.MqttError as exc:
            lost = f"lost: {_describe(exc)}"
        except BaseExceptionGroup as eg:  # from the inner TaskGroup
            mqtt, rest = eg.split(aiomqtt.MqttError)
            if mqtt is None or rest is not None:
                raise
            lost = f"lost: {_describe(_first_leaf(mqtt))}"
        except asyncio.CancelledError:
            await self._say_offline(client, status)
            raise
        if lost is None:
            await self._say_offline(client, status)
        return lost

    async def _outbound(self, client: aiomqtt.Client, sysid: int) -> None:
        wake = self._wake[sysid]
        while True:
            await wake.wait()
            wake.clear()
            if self._stopping.is_set():
                return
            latest = self._latest.pop(sysid, None)
            if latest is not None:
                await client.publish(latest[0], latest[1], qos=STATE_QOS)
                self.published += 1

    async def _follow_cells(self, client: aiomqtt.Client, view: CellView) -> None:
        """Keep the cell subscriptions on the own vehicles: subscribe first, then unsubscribe."""
        self._moved.set()  # a new session: subscribe the current cells at once
        while True:
            await self._moved.wait()
            self._moved.clear()
            change = view.plan(self._own_en)
            if change.add:
                cells = sorted(change.add)
                codes = await client.subscribe([(self.topics.cell_states(c), STATE_QOS)
                                                for c in cells])
                granted = [c for c, rc in zip(cells, codes, strict=True) if _granted(rc)]
                view.added(granted)
                if len(granted) < len(cells):
                    self.cell_refusals += len(cells) - len(granted)
                    log.warning("broker refused %d cell subscription(s) (ACL?), e.g. %s; "
                                "retry in %.0f s", len(cells) - len(granted),
                                self.topics.cell_states(next(c for c in cells if c not in granted)),
                                CELL_RETRY_S)
                    await asyncio.sleep(CELL_RETRY_S)
                    self._moved.set()
                    continue
            # Only now, with the new cells acknowledged, may the old ones go: no gap.
            if change.remove:
                await client.unsubscribe([self.topics.cell_states(c) for c in sorted(change.remove)])
                view.removed(change.remove)

    async def _inbound(self, client: aiomqtt.Client) -> None:
        commands = self.topics.all_commands()
        async for m in client.messages:
            payload = bytes(m.payload) if isinstance(m.payload, bytes | bytearray) else b""
            if self.commander is not None and m.topic.matches(commands):
                self.commands += 1
                out = self.commander(m.topic.value, payload, m.retain, self.clock())
                if out is not None:
                    try:
                        self._results.put_nowait(out)
                    except asyncio.QueueFull:
                        self.results_dropped += 1
                        log.warning("command answer on %s dropped: %d answers already waiting",
                                    out[0], MAX_PENDING_RESULTS)
                continue
            self.received += 1
            self.receiver(m.topic.value, payload, self.clock())

    async def _publish_results(self, client: aiomqtt.Client) -> None:
        while True:
            topic, payload = await self._results.get()
            await client.publish(topic, payload, qos=RESULT_QOS, retain=False)
            self.results_sent += 1

    async def _say_offline(self, client: aiomqtt.Client, status: str) -> None:
        # A clean DISCONNECT suppresses the will, so say it ourselves before leaving.
        with contextlib.suppress(aiomqtt.MqttError, TimeoutError):
            async with asyncio.timeout(OFFLINE_PUBLISH_TIMEOUT_S):
                await client.publish(status, OFFLINE, qos=STATUS_QOS, retain=True)


def _granted(rc: object) -> bool:
    """A SUBACK code that grants the subscription (MQTT 5 reason code or a 3.1.1 QoS)."""
    value = getattr(rc, "value", rc)
    return isinstance(value, int) and value < 0x80


def _first_leaf(eg: BaseException) -> BaseException:
    while isinstance(eg, BaseExceptionGroup):
        eg = eg.exceptions[0]
    return eg


def _describe(exc: BaseException) -> str:
    return str(exc) or type(exc).__name__
