"""A real Mosquitto for tests: free loopback ports, password file, ACL, TLS with a test-made CA.

Use ``make_pki(dir)`` once and ``Mosquitto(dir, pki, users)`` as a context manager from a
fixture in the test module. Two listeners: ``port`` (TLS, password) and ``mtls_port``
(TLS, password and a client certificate signed by the CA required).
"""

from __future__ import annotations

import contextlib
import os
import pwd
import secrets
import shutil
import signal
import socket
import subprocess
import time
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType

from companion.config import SwarmConfig
from companion.swarm.acl import acl_text
from companion.swarm.bridge import Edge, Remote, bridge_acl, bridge_conf
from companion.swarm.codec import Topics

MOSQUITTO = shutil.which("mosquitto") or "/usr/sbin/mosquitto"
MOSQUITTO_PASSWD = shutil.which("mosquitto_passwd") or "/usr/bin/mosquitto_passwd"
OPENSSL = shutil.which("openssl") or "/usr/bin/openssl"
START_TIMEOUT_S = 10.0
HOST = "127.0.0.1"
PREFIX = "companion"
SWARM = "test"
TOPICS = Topics(PREFIX, SWARM)


@dataclass(frozen=True)
class Pki:
    """A CA, a server certificate for 127.0.0.1/localhost, and one client certificate."""

    ca_crt: Path
    ca_key: Path
    server_crt: Path
    server_key: Path
    client_crt: Path
    client_key: Path


def _openssl(*args: str, cwd: Path) -> None:
    subprocess.run([OPENSSL, *args], cwd=cwd, check=True, capture_output=True, timeout=30)


def make_pki(d: Path) -> Pki:
    """Generate an EC P-256 CA and a server and a client certificate signed by it (openssl)."""
    d.mkdir(parents=True, exist_ok=True)
    ec = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes"]
    _openssl("req", "-x509", *ec, "-keyout", "ca.key", "-out", "ca.crt", "-days", "2",
             "-subj", "/CN=companion test CA",
             "-addext", "basicConstraints=critical,CA:TRUE",
             "-addext", "keyUsage=critical,keyCertSign,cRLSign", cwd=d)
    for name, ext in (
        ("server", "subjectAltName=IP:127.0.0.1,DNS:localhost\nextendedKeyUsage=serverAuth\n"),
        ("client", "extendedKeyUsage=clientAuth\n"),
    ):
        (d / f"{name}.ext").write_text(
            "basicConstraints=CA:FALSE\nkeyUsage=critical,digitalSignature\n" + ext
            + "authorityKeyIdentifier=keyid\nsubjectKeyIdentifier=hash\n")
        _openssl("req", *ec, "-keyout", f"{name}.key", "-out", f"{name}.csr",
                 "-subj", f"/CN={'localhost' if name == 'server' else 'vehicle1'}", cwd=d)
        _openssl("x509", "-req", "-in", f"{name}.csr", "-CA", "ca.crt", "-CAkey", "ca.key",
                 "-CAcreateserial", "-out", f"{name}.crt", "-days", "2", "-extfile", f"{name}.ext",
                 cwd=d)
    for k in ("ca.key", "server.key", "client.key"):
        (d / k).chmod(0o600)
    return Pki(d / "ca.crt", d / "ca.key", d / "server.crt", d / "server.key",
               d / "client.crt", d / "client.key")


def free_ports(n: int) -> list[int]:
    """n distinct free TCP ports on loopback (held open together so they differ)."""
    socks = []
    try:
        for _ in range(n):
            s = socket.socket()
            s.bind((HOST, 0))
            socks.append(s)
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


OPERATOR = "operator"  # may command every vehicle (companion.swarm.acl --operator)


def default_users(n: int = 6) -> dict[str, tuple[str, Sequence[int]]]:
    """vehicle1..vehicleN (each may write only its own sysid's topics), a read-only ground and
    an operator (no system ids of its own: listed in ``Mosquitto.operators``)."""
    users: dict[str, tuple[str, Sequence[int]]] = {
        f"vehicle{i}": (secrets.token_urlsafe(12), [i]) for i in range(1, n + 1)}
    users["ground"] = (secrets.token_urlsafe(12), [])
    users["bench"] = (secrets.token_urlsafe(12), list(range(1, 201)))
    users[OPERATOR] = (secrets.token_urlsafe(12), [])
    return users


@dataclass
class Mosquitto:
    """One broker process; ``kill()`` and ``start()`` again keep the same ports and files."""

    workdir: Path
    pki: Pki
    users: Mapping[str, tuple[str, Sequence[int]]] = field(default_factory=default_users)
    topics: Topics = TOPICS
    operators: Sequence[str] = (OPERATOR,)  # users of ``users`` who get the operator's ACL
    port: int = 0
    mtls_port: int = 0
    debug_log: bool = False  # Mosquitto logs ACL denials at debug level only
    nodelay: bool = True  # set_tcp_nodelay: without it Nagle adds ~40 ms to some messages
    extra_acl: str = ""  # appended to the generated ACL (a bridge's user block)
    extra_conf: str = ""  # appended to mosquitto.conf (a bridge's connection section)
    proc: subprocess.Popen[bytes] | None = None

    def __post_init__(self) -> None:
        self.workdir.mkdir(parents=True, exist_ok=True)
        if not self.port:
            self.port, self.mtls_port = free_ports(2)
        pw = self.workdir / "passwd"
        pw.unlink(missing_ok=True)
        for i, (user, (password, _)) in enumerate(self.users.items()):
            subprocess.run([MOSQUITTO_PASSWD, "-b", *(["-c"] if i == 0 else []), str(pw), user,
                            password], check=True, capture_output=True, timeout=30)
        pw.chmod(0o600)
        acl = self.workdir / "acl"
        acl.write_text(acl_text(self.topics, {u: ids for u, (_, ids) in self.users.items()
                                              if u not in self.operators},
                                [u for u in self.operators if u in self.users])
                       + ("\n" + self.extra_acl if self.extra_acl else ""))
        acl.chmod(0o600)
        tls = (f"cafile {self.pki.ca_crt}\ncertfile {self.pki.server_crt}\n"
               f"keyfile {self.pki.server_key}\n")
        (self.workdir / "mosquitto.conf").write_text(
            "per_listener_settings false\n"
            "allow_anonymous false\n"
            f"password_file {pw}\n"
            f"acl_file {acl}\n"
            "persistence false\n"
            f"set_tcp_nodelay {'true' if self.nodelay else 'false'}\n"
            f"log_dest file {self.log_path}\n"
            "log_type error\nlog_type warning\nlog_type notice\nlog_type information\n"
            + ("log_type debug\n" if self.debug_log else "") +
            "connection_messages true\n"
            # Running as root Mosquitto would switch to user mosquitto, who cannot read
            # the test's 0600 files.
            f"user {pwd.getpwuid(os.getuid()).pw_name}\n"
            f"\nlistener {self.port} {HOST}\n{tls}require_certificate false\n"
            f"\nlistener {self.mtls_port} {HOST}\n{tls}require_certificate true\n"
            + ("\n" + self.extra_conf if self.extra_conf else "")
        )

    @property
    def log_path(self) -> Path:
        """Mosquitto's own log (connections, denials)."""
        return self.workdir / "mosquitto.log"

    def log_text(self) -> str:
        """The broker log so far."""
        return self.log_path.read_text(errors="replace") if self.log_path.exists() else ""

    def password(self, user: str) -> str:
        """The generated password of a user."""
        return self.users[user][0]

    def credentials_file(self, user: str, password: str | None = None) -> Path:
        """A 0600 ``username:password`` file for a user (password overridable for tests)."""
        p = self.workdir / f"{user}.cred"
        p.write_text(f"{user}:{self.password(user) if password is None else password}\n")
        p.chmod(0o600)
        return p

    def swarm_config(self, user: str, **kw: object) -> SwarmConfig:
        """A [swarm] section pointing at this broker with the user's credentials."""
        args: dict[str, object] = dict(
            enabled=True, broker_host=HOST, broker_port=self.port, tls=True,
            ca_file=str(self.pki.ca_crt), credentials_file=str(self.credentials_file(user)),
            swarm_name=self.topics.swarm, topic_prefix=self.topics.prefix)
        args.update(kw)
        return SwarmConfig(**args)  # type: ignore[arg-type]

    def start(self) -> None:
        """Start the broker and wait until both listeners accept."""
        assert self.proc is None or self.proc.poll() is not None, "already running"
        self.proc = subprocess.Popen(
            [MOSQUITTO, "-c", str(self.workdir / "mosquitto.conf")],
            stdout=subprocess.DEVNULL, stderr=(self.workdir / "stderr").open("ab"))
        deadline = time.monotonic() + START_TIMEOUT_S
        pending = {self.port, self.mtls_port}
        while pending:
            if self.proc.poll() is not None:
                err = (self.workdir / "stderr").read_text(errors="replace")
                raise RuntimeError(f"mosquitto exited {self.proc.returncode}: {err}{self.log_text()}")
            if time.monotonic() > deadline:
                raise RuntimeError(f"mosquitto did not listen within {START_TIMEOUT_S} s")
            for port in list(pending):
                with contextlib.suppress(OSError), socket.create_connection((HOST, port), 0.2):
                    pending.discard(port)
            time.sleep(0.02)

    def kill(self) -> None:
        """SIGKILL: no goodbye to anyone (the broker-lost case)."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGKILL)
            self.proc.wait(10)

    def stop(self) -> None:
        """SIGTERM and wait."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                self.kill()

    def __enter__(self) -> Mosquitto:
        self.start()
        return self

    def __exit__(self, et: type[BaseException] | None, e: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.stop()


BRIDGE_USER = "bridge"  # the low side's broker logs in to the high side's as this user


def bridged_pair(workdir: Path, pki: Pki, edge: Edge, *, debug_log: bool = False,
                 users: Mapping[str, tuple[str, Sequence[int]]] | None = None,
                 ) -> tuple[Mosquitto, Mosquitto]:
    """Two brokers joined by the bridge companion.swarm.bridge generates: ``low`` serves the
    side below the edge and runs the bridge (TLS, password) to ``high``. Not started."""
    users = dict(default_users() if users is None else users)
    users[BRIDGE_USER] = (secrets.token_urlsafe(12), [])
    low_port, low_mtls, high_port, high_mtls = free_ports(4)
    remote = Remote(HOST, high_port, str(pki.ca_crt), BRIDGE_USER, users[BRIDGE_USER][0],
                    "bridge-low")
    high = Mosquitto(workdir / "high", pki, users, port=high_port, mtls_port=high_mtls,
                     debug_log=debug_log, extra_acl=bridge_acl(TOPICS, edge, "low", BRIDGE_USER))
    low = Mosquitto(workdir / "low", pki, users, port=low_port, mtls_port=low_mtls,
                    debug_log=debug_log, extra_conf=bridge_conf(TOPICS, edge, "low", remote))
    return low, high


def wait_bridged(high: Mosquitto, timeout_s: float = START_TIMEOUT_S) -> None:
    """Until the high broker has logged the low one's bridge connecting (TLS, password)."""
    deadline = time.monotonic() + timeout_s
    while " as bridge-low " not in high.log_text():
        if time.monotonic() > deadline:
            raise RuntimeError(f"bridge did not connect: {high.log_text()[-2000:]}")
        time.sleep(0.05)


@contextlib.contextmanager
def running_broker(workdir: Path) -> Iterator[Mosquitto]:
    """A fresh PKI and broker in ``workdir`` for the duration of the block."""
    with Mosquitto(workdir / "broker", make_pki(workdir / "pki")) as b:
        yield b
