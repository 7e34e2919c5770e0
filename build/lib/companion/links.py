"""Connection strings as MAVProxy users write them: udpin, udpout, tcp, tcpin, serial."""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Literal

LinkKind = Literal["udpin", "udpout", "tcp", "tcpin", "serial"]

DEFAULT_BAUD = 57600


@dataclass(frozen=True)
class Endpoint:
    """A parsed connection string; ``host``/``port`` for sockets, ``device``/``baud`` for serial."""

    kind: LinkKind
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 0

    def __str__(self) -> str:
        if self.kind == "serial":
            return f"{self.device},{self.baud}"
        return f"{self.kind}:{self.host}:{self.port}"


_SOCKET = re.compile(r"^(udpin|udpout|udp|tcp|tcpin):([^:\s]+|\[[0-9A-Fa-f:]+\]):(\d{1,5})$")
_SERIAL = re.compile(r"^(/dev/[^,\s]+|COM\d+)(?:[,:](\d+))?$")


def parse_connection_string(text: str) -> Endpoint:
    """Parse ``udpin:HOST:PORT``, ``udpout:HOST:PORT``, ``tcp:HOST:PORT`` or ``/dev/ttyX,BAUD``."""
    s = text.strip()
    m = _SOCKET.match(s)
    if m:
        kind, host, port_s = m.groups()
        port = int(port_s)
        if not 0 < port < 65536:
            raise ValueError(f"port must be 1-65535 in {text!r}")
        if kind == "udp":  # pymavlink treats plain "udp:" as listening
            kind = "udpin"
        return Endpoint(kind=kind, host=host.strip("[]"), port=port)  # type: ignore[arg-type]
    m = _SERIAL.match(s)
    if m:
        device, baud_s = m.groups()
        baud = int(baud_s) if baud_s else DEFAULT_BAUD
        if not 50 <= baud <= 20_000_000:
            raise ValueError(f"baud rate out of range in {text!r}")
        return Endpoint(kind="serial", device=device, baud=baud)
    raise ValueError(
        f"expected udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT or /dev/DEVICE,BAUD, got {text!r}"
    )
