"""A test-owned UDP relay between the daemon and the stub that records both directions."""

from __future__ import annotations

import asyncio
import time
from typing import cast


class UdpRelay(asyncio.DatagramProtocol):
    """daemon <-> relay <-> stub; every datagram is forwarded and kept with its arrival time."""

    def __init__(self, stub_addr: tuple[str, int]) -> None:
        self.stub = stub_addr
        self.daemon: tuple[str, int] | None = None
        self.to_stub: list[tuple[float, bytes]] = []  # what the daemon sent (monotonic time)
        self.to_daemon: list[tuple[float, bytes]] = []  # what the stub sent
        self.transport: asyncio.DatagramTransport | None = None

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = cast(asyncio.DatagramTransport, transport)

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        assert self.transport is not None
        if addr[1] == self.stub[1]:
            self.to_daemon.append((time.monotonic(), data))
            if self.daemon is not None:
                self.transport.sendto(data, self.daemon)
        else:
            self.daemon = addr
            self.to_stub.append((time.monotonic(), data))
            self.transport.sendto(data, self.stub)
