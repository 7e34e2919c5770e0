"""The control socket: the JSON-lines protocol with literal bytes, socket paths, the Unix server."""

from __future__ import annotations

import asyncio
import json
import os
import socket
import stat
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import pytest

from companion.control import (
    MAX_REQUEST_BYTES,
    SOCKET_NAME,
    SYSTEMD_RUNTIME_DIR,
    ControlCore,
    ControlServer,
    ControlUnavailable,
    Refused,
    bind_socket,
    client_socket_paths,
    default_socket_path,
    request,
)
from companion.errors import ServiceError


def status(args: Mapping[str, Any]) -> dict[str, Any]:
    return {"vehicles": [], "echo": dict(args)}


def refuse(args: Mapping[str, Any]) -> None:
    raise Refused("vehicle 9 is not in the fleet")


def crash(args: Mapping[str, Any]) -> None:
    raise ZeroDivisionError


HANDLERS = {"status": status, "goto": refuse, "crash": crash}


def answers(core: ControlCore, data: bytes) -> list[dict[str, Any]]:
    out = core.receive(data)
    assert all(line.endswith(b"\n") and line.count(b"\n") == 1 for line in out)
    return [json.loads(line) for line in out]


def test_one_answer_per_request_line() -> None:
    core = ControlCore(HANDLERS)
    assert answers(core, b'{"command": "status", "x": 1}\n') == [
        {"ok": True, "result": {"vehicles": [], "echo": {"x": 1}}}]


def test_request_split_across_reads_and_two_in_one_read() -> None:
    core = ControlCore(HANDLERS)
    assert answers(core, b'{"comm') == []
    assert answers(core, b'and": "status"}\n{"command": "status"}\n') == [
        {"ok": True, "result": {"vehicles": [], "echo": {}}}] * 2


def test_unknown_command_refused_with_the_known_ones() -> None:
    [a] = answers(ControlCore(HANDLERS), b'{"command": "fly-home"}\n')
    assert a == {"ok": False, "error": "unknown command 'fly-home' (known: crash, goto, status)"}


@pytest.mark.parametrize(("line", "reason"), [
    (b"status\n", "not a JSON object"),
    (b'["status"]\n', "not a JSON object"),
    (b"\xff\xfe\n", "not a JSON object"),
    (b'{"cmd": "status"}\n', 'missing "command"'),
    (b'{"command": 7}\n', 'missing "command"'),
    (b"\n", "not a JSON object"),
    # Python's json takes NaN and Infinity; a goal made of them must never reach a handler.
    (b'{"command": "goto", "vehicle": 1, "east_m": NaN}\n', "not a JSON object"),
    (b'{"command": "goto", "vehicle": 1, "north_m": -Infinity}\n', "not a JSON object"),
    (b"[" * 60_000 + b"\n", "not a JSON object"),  # deeper than the recursion limit
])
def test_malformed_requests_refused(line: bytes, reason: str) -> None:
    assert answers(ControlCore(HANDLERS), line) == [{"ok": False, "error": reason}]


def test_handler_refusal_and_handler_bug_are_answers_not_crashes() -> None:
    core = ControlCore(HANDLERS)
    assert answers(core, b'{"command": "goto"}\n{"command": "crash"}\n{"command": "status"}\n') == [
        {"ok": False, "error": "vehicle 9 is not in the fleet"},
        {"ok": False, "error": "internal error in 'crash' (see the daemon's log)"},
        {"ok": True, "result": {"vehicles": [], "echo": {}}},
    ]


def test_overlong_request_closes_the_connection() -> None:
    core = ControlCore(HANDLERS)
    [a] = answers(core, b"x" * (MAX_REQUEST_BYTES + 1))
    assert a == {"ok": False, "error": f"request longer than {MAX_REQUEST_BYTES} bytes"}
    assert core.closed
    assert core.receive(b'{"command": "status"}\n') == []


def test_default_socket_path_order() -> None:
    assert default_socket_path({"RUNTIME_DIRECTORY": "/run/companion:/run/other",
                                "XDG_RUNTIME_DIR": "/run/user/5"}, uid=5) == \
        Path("/run/companion/control.sock")
    assert default_socket_path({"XDG_RUNTIME_DIR": "/run/user/5"}, uid=5) == \
        Path("/run/user/5/companion/control.sock")
    assert default_socket_path({}, uid=5) == Path("/tmp/companion-5/control.sock")


def test_client_tries_the_service_socket_then_its_own() -> None:
    assert client_socket_paths("/srv/c.sock", {}) == [Path("/srv/c.sock")]
    assert client_socket_paths("", {"XDG_RUNTIME_DIR": "/run/user/5"}) == [
        SYSTEMD_RUNTIME_DIR / SOCKET_NAME, Path("/run/user/5/companion/control.sock")]
    assert client_socket_paths("", {"RUNTIME_DIRECTORY": str(SYSTEMD_RUNTIME_DIR)}) == [
        SYSTEMD_RUNTIME_DIR / SOCKET_NAME]


def test_socket_is_owner_only_in_an_owner_only_directory(tmp_path: Path) -> None:
    path = tmp_path / "run" / "control.sock"
    s = bind_socket(path)
    try:
        assert stat.S_IMODE(path.stat().st_mode) == 0o600
        assert stat.S_IMODE(path.parent.stat().st_mode) == 0o700
        assert path.is_socket()
    finally:
        s.close()


def test_directory_open_to_others_is_refused(tmp_path: Path) -> None:
    d = tmp_path / "open"
    d.mkdir(mode=0o755)
    d.chmod(0o755)
    with pytest.raises(ServiceError, match=r"is mode 0755; chmod 0700"):
        bind_socket(d / "control.sock")


def test_socket_left_behind_is_replaced_but_a_live_one_is_not(tmp_path: Path) -> None:
    path = tmp_path / "run" / "control.sock"
    stale = bind_socket(path)
    stale.close()  # the file stays, nobody listens: a killed daemon's
    live = bind_socket(path)
    try:
        with pytest.raises(ServiceError, match="in use by another daemon"):
            bind_socket(path)
    finally:
        live.close()


def test_client_without_daemon_gets_one_line(tmp_path: Path) -> None:
    with pytest.raises(ControlUnavailable, match=r"^no companion daemon is running \(.*no such socket\)$"):
        request([tmp_path / "none.sock"], {"command": "status"})


def test_client_not_allowed_is_told_so(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    def denied(self: socket.socket, address: str) -> None:
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(socket.socket, "connect", denied)
    with pytest.raises(ControlUnavailable, match=r"x.sock: permission denied \(owner-only socket"):
        request([tmp_path / "x.sock"], {"command": "status"})


async def test_server_answers_clients_and_removes_its_socket(tmp_path: Path) -> None:
    path = tmp_path / "run" / "control.sock"
    async with ControlServer(path, HANDLERS) as server:
        task = asyncio.create_task(server.serve())
        try:
            ans = await asyncio.to_thread(request, [tmp_path / "missing.sock", path], {"command": "status"})
            assert ans == {"ok": True, "result": {"vehicles": [], "echo": {}}}
            # One connection, several requests, answers in order.
            reader, writer = await asyncio.open_unix_connection(str(path))
            writer.write(b'{"command": "nope"}\n{"command": "status"}\n')
            first = json.loads(await reader.readline())
            second = json.loads(await reader.readline())
            assert first["ok"] is False and second["ok"] is True
            writer.close()
            await writer.wait_closed()
        finally:
            task.cancel()
            with pytest.raises(asyncio.CancelledError):
                await task
    assert not path.exists()


async def test_server_keeps_a_socket_that_is_no_longer_its_own(tmp_path: Path) -> None:
    path = tmp_path / "run" / "control.sock"
    async with ControlServer(path, HANDLERS):
        os.unlink(path)
        other = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        other.bind(str(path))  # a newer daemon took the path over
    assert path.is_socket()
    other.close()
