"""The control socket: one JSON request per line in, one JSON answer per line out.

``ControlCore`` is the protocol, sans-IO (bytes of one connection in, answer lines out);
``ControlServer`` its asyncio Unix-socket layer, which only moves bytes; ``request`` the
blocking client every `companion` client command uses. A request is
``{"command": NAME, ...arguments}``; the answer is ``{"ok": true, "result": ...}`` or
``{"ok": false, "error": REASON}``, and an unknown or malformed request is refused with
its reason and changes nothing.

The socket is owner-only (0600 in a 0700 directory). Its path is ``[daemon] control_socket``,
else ``$RUNTIME_DIRECTORY/control.sock`` (systemd's ``RuntimeDirectory=``), else
``$XDG_RUNTIME_DIR/companion/control.sock``, else ``/tmp/companion-UID/control.sock``.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import os
import socket
import stat
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from companion.errors import CompanionError, ServiceError
from companion.strictjson import JsonRejected, json_object

log = logging.getLogger("companion.control")

SOCKET_NAME = "control.sock"
SYSTEMD_RUNTIME_DIR = Path("/run/companion")  # the unit's RuntimeDirectory=companion
MAX_REQUEST_BYTES = 64 * 1024  # a longer line is refused and the connection closed
MAX_CLIENTS = 16  # connections served at once; more are refused
READ_CHUNK_BYTES = 4096
IDLE_TIMEOUT_S = 30.0  # the server closes a connection silent for this long
CLIENT_TIMEOUT_S = 5.0  # the client gives up on an answer after this long
PROBE_TIMEOUT_S = 1.0  # checking whether a socket file left behind still has a server
DIR_MODE = 0o700
SOCKET_MODE = 0o600

Handler = Callable[[Mapping[str, Any]], Any]


class Refused(CompanionError):
    """A request a handler will not carry out: the reason goes back to the client."""


class ControlUnavailable(CompanionError):
    """No daemon answers on the control socket (or it answered something unreadable)."""


# --- Paths -----------------------------------------------------------------------------------


def default_socket_path(env: Mapping[str, str] | None = None, uid: int | None = None) -> Path:
    """Where the daemon puts its socket when ``[daemon] control_socket`` is not set."""
    e = os.environ if env is None else env
    runtime = e.get("RUNTIME_DIRECTORY", "").split(":")[0]
    if runtime:
        return Path(runtime) / SOCKET_NAME
    xdg = e.get("XDG_RUNTIME_DIR", "")
    if xdg:
        return Path(xdg) / "companion" / SOCKET_NAME
    return Path("/tmp") / f"companion-{os.getuid() if uid is None else uid}" / SOCKET_NAME


def client_socket_paths(configured: str, env: Mapping[str, str] | None = None) -> list[Path]:
    """Where a client looks, in order: the configured path, else the daemon's default as the
    service (``/run/companion``) and as this user."""
    if configured:
        return [Path(configured)]
    own = default_socket_path(env)
    service = SYSTEMD_RUNTIME_DIR / SOCKET_NAME
    return [own] if own == service else [service, own]


# --- The protocol (sans-IO) ------------------------------------------------------------------


def encode(obj: Any) -> bytes:
    """One answer or request as one line of JSON (no NaN: JSON has none)."""
    return json.dumps(obj, separators=(",", ":"), allow_nan=False).encode() + b"\n"


def refusal(reason: str) -> dict[str, Any]:
    """The answer to a request that was not carried out."""
    return {"ok": False, "error": reason}


@dataclass
class ControlCore:
    """One connection's protocol: ``receive(bytes)`` -> answer lines; ``closed`` once it must end."""

    handlers: Mapping[str, Handler]
    _buf: bytearray = field(default_factory=bytearray)
    closed: bool = False

    def receive(self, data: bytes) -> list[bytes]:
        """Bytes from the client; every complete line gets exactly one answer line."""
        out: list[bytes] = []
        if self.closed:
            return out
        self._buf += data
        while True:
            end = self._buf.find(b"\n")
            if end < 0:
                break
            line = bytes(self._buf[:end])
            del self._buf[:end + 1]
            out.append(encode(self.answer(line)))
        if len(self._buf) > MAX_REQUEST_BYTES:
            self.closed = True
            self._buf.clear()
            out.append(encode(refusal(f"request longer than {MAX_REQUEST_BYTES} bytes")))
        return out

    def answer(self, line: bytes) -> dict[str, Any]:
        """The answer to one request line."""
        try:
            req = json_object(line, MAX_REQUEST_BYTES)
        except JsonRejected:
            return refusal("not a JSON object")
        return dispatch(self.handlers, req)


def dispatch(handlers: Mapping[str, Handler], req: Any) -> dict[str, Any]:
    """The answer to one decoded request: the one place a command reaches its handler.

    The control socket (``ControlCore``) and the swarm's MQTT command topics
    (``companion.swarm.commands``) both come here, so a command means the same on each.
    """
    if not isinstance(req, dict):
        return refusal("not a JSON object")
    name = req.get("command")
    if not isinstance(name, str):
        return refusal('missing "command"')
    handler = handlers.get(name)
    if handler is None:
        known = ", ".join(sorted(handlers))
        return refusal(f"unknown command {name!r} (known: {known})")
    args = {k: v for k, v in req.items() if k != "command"}
    try:
        result = handler(args)
    except Refused as exc:
        return refusal(str(exc))
    except Exception:  # a bug in one handler must not take the daemon down
        log.exception("control command %s failed", name)
        return refusal(f"internal error in {name!r} (see the daemon's log)")
    return {"ok": True, "result": result}


# --- The asyncio server ----------------------------------------------------------------------


def _private_dir(d: Path) -> None:
    """Create ``d`` (0700) or check that an existing one is ours and owner-only."""
    try:
        d.mkdir(mode=DIR_MODE, parents=True, exist_ok=True)
        st = d.stat()
    except OSError as exc:
        raise ServiceError(f"control socket directory {d}: {exc.strerror}") from None
    if st.st_uid != os.getuid():
        raise ServiceError(f"control socket directory {d} belongs to uid {st.st_uid}, not us")
    if stat.S_IMODE(st.st_mode) & 0o077:
        raise ServiceError(f"control socket directory {d} is mode "
                           f"{stat.S_IMODE(st.st_mode):04o}; chmod 0700")


def _in_use(path: Path) -> bool:
    """True if a server answers on the socket file ``path``."""
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.settimeout(PROBE_TIMEOUT_S)
    try:
        s.connect(str(path))
    except OSError:
        return False
    finally:
        s.close()
    return True


def bind_socket(path: Path) -> socket.socket:
    """A listening Unix socket at ``path`` (0600, directory 0700); ServiceError if not possible."""
    _private_dir(path.parent)
    if path.is_socket() or path.exists():
        if not path.is_socket():
            raise ServiceError(f"control socket {path} exists and is not a socket")
        if _in_use(path):
            raise ServiceError(f"control socket {path} is in use by another daemon")
        path.unlink()  # left behind by a daemon that was killed
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    old = os.umask(0o177)  # the socket is created 0600, never briefly wider
    try:
        s.bind(str(path))
        os.chmod(path, SOCKET_MODE)
        s.listen()
    except OSError as exc:
        s.close()
        raise ServiceError(f"control socket {path}: {exc.strerror}") from None
    finally:
        os.umask(old)
    s.setblocking(False)
    return s


class ControlServer:
    """``async with ControlServer(path, handlers) as s: await s.serve()``: the socket's lifetime."""

    def __init__(self, path: Path, handlers: Mapping[str, Handler]) -> None:
        self.path = path
        self.handlers = handlers
        self._sock: socket.socket | None = None
        self._ino = -1  # the socket file's inode: only ours is removed on exit
        self._clients = 0

    def bind(self) -> None:
        """Bind the socket now (ServiceError if it cannot be had); ``async with`` does it if not."""
        if self._sock is None:
            self._sock = bind_socket(self.path)
            self._ino = self.path.stat().st_ino

    async def __aenter__(self) -> ControlServer:
        self.bind()
        return self

    async def __aexit__(self, *exc: object) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None
            with contextlib.suppress(OSError):
                # A newer daemon may have taken the path over: leave its socket alone.
                if self.path.stat().st_ino == self._ino:
                    self.path.unlink()

    async def serve(self) -> None:
        """Accept connections until cancelled."""
        assert self._sock is not None
        server = await asyncio.start_unix_server(self._client, sock=self._sock,
                                                 limit=MAX_REQUEST_BYTES)
        async with server:
            log.info("control socket %s", self.path)
            await server.serve_forever()

    async def _client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self._clients += 1
        try:
            if self._clients > MAX_CLIENTS:
                writer.write(encode(refusal(f"more than {MAX_CLIENTS} clients at once")))
                await writer.drain()
                return
            core = ControlCore(self.handlers)
            while not core.closed:
                async with asyncio.timeout(IDLE_TIMEOUT_S):
                    data = await reader.read(READ_CHUNK_BYTES)
                if not data:
                    break
                for line in core.receive(data):
                    writer.write(line)
                await writer.drain()
        except (TimeoutError, ConnectionError):
            pass
        finally:
            self._clients -= 1
            writer.close()
            with contextlib.suppress(ConnectionError, OSError):
                await writer.wait_closed()


# --- The client ------------------------------------------------------------------------------


def request(paths: list[Path], req: Mapping[str, Any],
            timeout_s: float = CLIENT_TIMEOUT_S) -> dict[str, Any]:
    """Send one request to the first socket that answers; its answer (ControlUnavailable if none)."""
    tried: list[str] = []
    for path in paths:
        s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        s.settimeout(timeout_s)
        try:
            try:
                s.connect(str(path))
            except FileNotFoundError:
                tried.append(f"{path}: no such socket")
                continue
            except PermissionError:
                # A daemon is there, but its socket is owner-only.
                raise ControlUnavailable(f"{path}: permission denied (owner-only socket: run as "
                                         "root or as the daemon's user)") from None
            except OSError as exc:
                tried.append(f"{path}: {exc.strerror}")
                continue
            s.sendall(encode(dict(req)))
            buf = b""
            while not buf.endswith(b"\n"):
                chunk = s.recv(1 << 16)
                if not chunk:
                    break
                buf += chunk
        except TimeoutError:
            raise ControlUnavailable(f"no answer on {path} within {timeout_s:g} s") from None
        except OSError as exc:
            raise ControlUnavailable(f"{path}: {exc.strerror}") from None
        finally:
            s.close()
        try:
            ans = json.loads(buf.decode("utf-8"))
        except (UnicodeDecodeError, ValueError):
            raise ControlUnavailable(f"unreadable answer on {path}") from None
        if not isinstance(ans, dict):
            raise ControlUnavailable(f"unreadable answer on {path}")
        return ans
    raise ControlUnavailable("no companion daemon is running (" + "; ".join(tried) + ")")
