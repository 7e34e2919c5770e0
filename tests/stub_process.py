"""Run a real `sitl-stub` process for integration tests (free ports from the OS, clean stop)."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from types import TracebackType

from companion.demo import free_udp_ports

__all__ = ["StubProcess", "free_consecutive_udp_ports", "free_udp_ports", "write"]

READY_TIMEOUT_S = 10.0


def free_consecutive_udp_ports(n: int) -> int:
    """A base port P with P..P+n-1 free (probed)."""
    for _ in range(50):
        base = free_udp_ports(1)[0]
        if base + n > 65535:
            continue
        socks = []
        try:
            for k in range(n):
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(s)
                s.bind(("127.0.0.1", base + k))
            return base
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise RuntimeError("no run of free UDP ports")


class StubProcess:
    """``with StubProcess(args) as p``: start, wait for every 'vehicle N' ready line, stop."""

    def __init__(self, args: list[str], n_vehicles: int = 1,
                 ready_timeout_s: float = READY_TIMEOUT_S) -> None:
        self.args = args
        self.n = n_vehicles
        self.ready_timeout_s = ready_timeout_s
        self.proc: subprocess.Popen[str] | None = None
        self.ready_lines: list[str] = []
        self.returncode: int | None = None
        self.stderr = ""

    def __enter__(self) -> StubProcess:
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "sitl_stub", *self.args],
            stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True, env=env,
        )
        assert self.proc.stderr is not None
        deadline = time.monotonic() + self.ready_timeout_s
        while len(self.ready_lines) < self.n:
            line = self.proc.stderr.readline()
            if not line:
                raise RuntimeError(f"sitl-stub exited early: rc={self.proc.wait()}")
            if line.startswith("vehicle "):
                self.ready_lines.append(line.strip())
            if time.monotonic() > deadline:
                raise RuntimeError("sitl-stub not ready in time")
        return self

    def stop(self) -> int:
        """SIGTERM, wait, return the exit status."""
        assert self.proc is not None
        if self.returncode is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                _, err = self.proc.communicate(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                _, err = self.proc.communicate()
            self.stderr = err or ""
            self.returncode = self.proc.returncode
        return self.returncode

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()


def write(path: Path, text: str) -> Path:
    """Write ``text`` to ``path`` and return it."""
    path.write_text(text, encoding="utf-8")
    return path
