"""A UDP link asks the kernel for a large receive buffer, and says so in one line when capped."""

from __future__ import annotations

import asyncio
import contextlib
import logging
import socket
from typing import Any

import pytest

from companion import mavlink as mc
from companion import transport
from companion.demo import free_udp_ports
from companion.transport import UDP_RECV_BUFFER_BYTES, Link


def _rmem_max() -> int:
    with open("/proc/sys/net/core/rmem_max", encoding="ascii") as f:
        return int(f.read())


async def _open(text: str) -> tuple[Link, asyncio.Task[None]]:
    link = Link(text, lambda *a: None, mc.MavlinkPeer, 1)
    task = asyncio.create_task(link.run())
    await asyncio.wait_for(link.started.wait(), 5.0)
    return link, task


async def test_udpin_link_gets_the_receive_buffer_the_kernel_allows(
        caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.INFO, logger="companion.transport"):
        link, task = await _open(f"udpin:127.0.0.1:{free_udp_ports(1)[0]}")
        try:
            assert link._udp is not None
            sock: Any = link._udp.get_extra_info("socket")
            got = sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
        finally:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task
    # Linux grants min(asked, rmem_max) and reports twice that.
    assert got >= 2 * min(UDP_RECV_BUFFER_BYTES, _rmem_max())
    capped = [r for r in caplog.records if "kernel receive buffer" in r.getMessage()]
    assert len(capped) == (1 if got < UDP_RECV_BUFFER_BYTES else 0)


async def test_a_capped_grant_is_one_line(caplog: pytest.LogCaptureFixture,
                                          monkeypatch: pytest.MonkeyPatch) -> None:
    # Ask for more than any kernel here grants: the grant is smaller, and the log says so once.
    monkeypatch.setattr(transport, "UDP_RECV_BUFFER_BYTES", 16 * _rmem_max() + 1)
    with caplog.at_level(logging.INFO, logger="companion.transport"):
        _, task = await _open(f"udpin:127.0.0.1:{free_udp_ports(1)[0]}")
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task
    lines = [r.getMessage() for r in caplog.records if "kernel receive buffer" in r.getMessage()]
    assert len(lines) == 1 and "net.core.rmem_max" in lines[0], lines
