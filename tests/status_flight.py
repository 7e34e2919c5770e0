"""A real flight for the status tests: `sitl-stub` and `companion run` with [status] on loopback."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import time
import urllib.request
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from companion.demo import free_udp_ports
from tests.configs import PLANNER, STUB, TomlValue, header, obstacle, table, udpout, vehicle
from tests.harness import Stack

SPACING_M = 100.0  # vehicles fly north side by side this far apart
OBSTACLE = ((SPACING_M / 2, 200.0), 10.0)  # between the first two lines: clearance 40 m at best
READY_TIMEOUT_S = 20.0  # daemon's control socket answering
FLYING_TIMEOUT_S = 60.0  # every vehicle armed in GUIDED and commanded (room for a loaded machine)


@dataclass(frozen=True)
class Flight:
    """A running stub and daemon: the config (to find the socket) and the HTTP base URL."""

    config: Path
    url: str
    n: int


def free_tcp_port() -> int:
    """A loopback TCP port the OS says is free right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def flight_config(n: int, ports: list[int], tmp: Path, http_port: int,
                  status: Mapping[str, TomlValue]) -> str:
    """``n`` vehicles SPACING_M apart flying 400 m north past OBSTACLE; [status] on ``http_port``."""
    text = header(planner=PLANNER, stub=STUB,
                  daemon={"auto_takeoff": True, "takeoff_alt_m": 10.0,
                          "control_socket": tmp / "run" / "control.sock"})
    text += table("[status]", {"http_listen": f"127.0.0.1:{http_port}", **status})
    for k in range(n):
        e = k * SPACING_M
        text += vehicle(k + 1, udpout(ports[k]), start=(e, 0.0, 0.0), goal=(e, 400.0, 10.0))
    return text + obstacle(*OBSTACLE)


def companion(*args: str, timeout: float = 30.0) -> subprocess.CompletedProcess[str]:
    """Run `companion ARGS` as a process."""
    return subprocess.run([sys.executable, "-m", "companion", *args], capture_output=True,
                          text=True, timeout=timeout, check=False)


def status(config: Path) -> dict[str, Any]:
    """`companion status --json` of the flight's daemon."""
    r = companion("status", "--config", str(config), "--json")
    assert r.returncode == 0, r.stderr
    out: dict[str, Any] = json.loads(r.stdout)
    return out


def http_get(url: str, headers: Mapping[str, str] | None = None) -> tuple[int, str]:
    """Status and body of a GET (errors included)."""
    req = urllib.request.Request(url, headers=dict(headers or {}))
    try:
        with urllib.request.urlopen(req, timeout=10) as r:
            return int(r.status), r.read().decode()
    except urllib.error.HTTPError as exc:
        return int(exc.code), exc.read().decode()


@contextmanager
def flying(tmp: Path, n: int = 2, status_keys: Mapping[str, TomlValue] | None = None) -> Iterator[Flight]:
    """Start the stub and the daemon, wait until every vehicle is commanded, stop both after."""
    ports = free_udp_ports(n)
    http_port = free_tcp_port()
    cfg = tmp / "flight.toml"
    cfg.write_text(flight_config(n, ports, tmp, http_port, status_keys or {}))
    with Stack(tmp, cfg) as stack:
        stack.start_stub(n, truth=False)
        proc = stack.start_daemon()
        deadline = time.monotonic() + READY_TIMEOUT_S + FLYING_TIMEOUT_S
        while True:
            assert proc.poll() is None, stack.daemon_log.read_text()
            r = companion("status", "--config", str(cfg), "--json")
            if r.returncode == 0:
                vs = json.loads(r.stdout)["vehicles"]
                if all(v["armed"] and v["mode"] == "GUIDED" and v["setpoint_hz"] > 0
                       and v["up_m"] is not None and v["up_m"] > 5.0 for v in vs):
                    break
            assert time.monotonic() < deadline, r.stdout + r.stderr
            time.sleep(0.5)
        yield Flight(cfg, f"http://127.0.0.1:{http_port}", n)
