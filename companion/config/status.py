"""[status]: the control socket's neighbour, the live map and the metrics listener."""

from __future__ import annotations

from dataclasses import dataclass

from companion.config.reader import Reader
from companion.config.swarm import is_loopback


@dataclass(frozen=True)
class StatusConfig:
    """`[status]`: the live map and Prometheus metrics over HTTP (off unless http_listen is set)."""

    http_listen: str = ""  # "HOST:PORT"; "": no HTTP listener
    token_file: str = ""  # 0600 file with the bearer token; required off loopback
    metrics: bool = False  # /metrics (Prometheus) on the same listener
    map_rate_hz: float = 4.0  # live-map snapshots per second while someone watches
    safety_window_s: float = 60.0  # minimum separation / clearance metrics cover this long

    @property
    def host_port(self) -> tuple[str, int]:
        """``http_listen`` split (validated by parse_config); IPv6 hosts without brackets."""
        host, _, port = self.http_listen.rpartition(":")
        return host.strip("[]"), int(port)


def read_status(r: Reader | None) -> StatusConfig:
    d = StatusConfig()
    if r is None:
        return d
    s = StatusConfig(
        http_listen=r.string("http_listen", d.http_listen),
        token_file=r.string("token_file", d.token_file),
        metrics=r.boolean("metrics", d.metrics),
        map_rate_hz=r.number("map_rate_hz", d.map_rate_hz, lo=0.1, hi=20.0),
        safety_window_s=r.number("safety_window_s", d.safety_window_s, lo=1.0, hi=86400.0),
    )
    if s.http_listen:
        host, sep, port = s.http_listen.rpartition(":")
        if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
            r.error("http_listen", f'expected "HOST:PORT" (port 1-65535), got {s.http_listen!r}')
            s = StatusConfig()
    if s.http_listen and not s.token_file and not is_loopback(s.host_port[0]):
        r.error("token_file", f"is required when http_listen is not on loopback ({s.http_listen})")
    if s.metrics and not s.http_listen:
        r.error("metrics", "needs http_listen (metrics are served on that listener)")
    r.done()
    return s
