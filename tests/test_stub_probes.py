"""The behavioural probes (tests/probes.py) against each sitl-stub personality, a real process.

The same probes, with the same literal values, run against real ArduCopter and PX4 SITL in
tests/sitl/test_probes.py. The stub is set up as the real ones are reached: ArduCopter's two
links are two TCP connections (SERIAL0, SERIAL1: two channels); PX4's onboard link pushes to
a port we listen on (``--out udp:...``, as PX4 sends to 14540 + i) and its second link
listens for us (as PX4's GCS link does). The ArduPilot stub simulates ADS-B traffic
(``[adsb_sim]``, as ArduCopter's SIM_ADSB_COUNT). Stub settings are its defaults.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.probes import ARDUPILOT, PROBES, PX4, Link, Target, probe_names
from tests.stub_process import StubProcess, free_udp_ports, write

pytestmark = pytest.mark.integration

SYSID = 7
ADSB_AIRCRAFT = 3
STUB_READY_TIMEOUT_S = 30.0  # a fresh process on a busy machine (each boot is one)
SITE = {ARDUPILOT: (-35.363261, 149.165230, 584.0), PX4: (47.397742, 8.545594, 488.0)}


def _free_tcp_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class StubTarget(Target):
    """A ``sitl-stub`` process with one vehicle of one personality; a boot is a new process."""

    def __init__(self, autopilot: str, root: Path) -> None:
        super().__init__(f"stub-{autopilot}", autopilot, SYSID,
                         traffic=ADSB_AIRCRAFT if autopilot == ARDUPILOT else 0)
        self.root = root
        lat, lon, alt = SITE[autopilot]
        text = f"[origin]\nlat_deg = {lat}\nlon_deg = {lon}\nalt_m = {alt}\n"
        text += f'[stub]\nautopilot = "{autopilot}"\n'
        if autopilot == ARDUPILOT:
            self.port = _free_tcp_port()
            link = f"tcp:127.0.0.1:{self.port}"
            text += f"[adsb_sim]\ncount = {ADSB_AIRCRAFT}\nradius_m = 300.0\nalt_m = 50.0\n"
            self.args: list[str] = []
        else:
            self.onboard, self.gcs = free_udp_ports(2)
            link = f"udpout:127.0.0.1:{self.gcs}"
            self.args = ["--out", f"udp:127.0.0.1:{self.onboard}"]
        text += (f"[[vehicle]]\nsystem_id = {SYSID}\nlink = \"{link}\"\n"
                 "goal = { east_m = 0.0, north_m = 0.0, up_m = 10.0 }\n")
        self.config = write(root / f"{self.name}.toml", text)

    def start(self) -> tuple[Link, Link]:
        self.proc = StubProcess(["--config", str(self.config), *self.args],
                                ready_timeout_s=STUB_READY_TIMEOUT_S).__enter__()
        if self.autopilot == ARDUPILOT:
            url = f"tcp:127.0.0.1:{self.port}"
            return (Link(url, SYSID, 245, "tcp 1").open(), Link(url, SYSID, 246, "tcp 2").open())
        return (Link(f"udpin:127.0.0.1:{self.onboard}", SYSID, 245, "onboard").open(),
                Link(f"udpout:127.0.0.1:{self.gcs}", SYSID, 246, "gcs").open())


def _target(autopilot: str, tmp_path_factory: pytest.TempPathFactory) -> Iterator[StubTarget]:
    t = StubTarget(autopilot, tmp_path_factory.mktemp(f"probes-{autopilot}"))
    t.boot()
    try:
        yield t
    finally:
        t.stop()


@pytest.fixture(scope="module")
def ardupilot(tmp_path_factory: pytest.TempPathFactory) -> Iterator[StubTarget]:
    """The ArduPilot personality, shared by its probes."""
    yield from _target(ARDUPILOT, tmp_path_factory)


@pytest.fixture(scope="module")
def px4(tmp_path_factory: pytest.TempPathFactory) -> Iterator[StubTarget]:
    """The PX4 personality, shared by its probes."""
    yield from _target(PX4, tmp_path_factory)


@pytest.mark.parametrize("probe", probe_names(ARDUPILOT))
def test_ardupilot(ardupilot: StubTarget, probe: str) -> None:
    PROBES[probe](ardupilot)


@pytest.mark.parametrize("probe", probe_names(PX4))
def test_px4(px4: StubTarget, probe: str) -> None:
    PROBES[probe](px4)
