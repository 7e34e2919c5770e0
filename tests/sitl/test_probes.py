"""The behavioural probes (tests/probes.py) against real ArduCopter 4.7-dev SITL and PX4 main SIH.

One booted autopilot per kind is shared by its probes (a module fixture); the probes that
need an untouched autopilot (arming after boot, a link's default streams) come first and
reboot it only when something ran before them. ArduCopter runs with the ADS-B simulator
(SIM_ADSB_COUNT aircraft). What each probe measured goes to ``out/sitl/probes.jsonl``.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.probes import ARDUPILOT, PROBES, PX4, Link, Target, probe_names
from tests.sitl.autopilots import AP_HOME, PX4_ONBOARD_OUT_BASE, ArduCopter, Px4, SitlBinaries
from tests.sitl.flight import out_root

# Instance numbers of this module (other real-autopilot tests use others on this machine).
AP_INSTANCE = 6  # SERIAL0 tcp 5820, SERIAL1 5822
PX4_INSTANCE = 6  # onboard link udp 14546 / 14586, GCS link 18576
ADSB_AIRCRAFT = 3
ADSB_PARAMS: dict[str, float] = {
    "SERIAL5_PROTOCOL": 2, "ADSB_TYPE": 1, "SIM_ADSB_TYPES": 1, "SIM_ADSB_RADIUS": 300,
    "SIM_ADSB_ALT": AP_HOME[2] + 50.0, "ADSB_LIST_RADIUS": 600,
}
# SIM_ADSB_COUNT is set at run time: in a defaults file it turns SERIAL1 into the ADS-B device.


def _real_time_priority(proc: object) -> None:
    """The autopilot at normal priority even when the tests run niced (a starved SITL fails)."""
    pid = getattr(proc, "pid", None)
    if pid is not None:
        with contextlib.suppress(OSError):  # not permitted: it keeps the tests' priority
            os.setpriority(os.PRIO_PGRP, pid, 0)


class SitlTarget(Target):
    """A real autopilot of ``tests.sitl.autopilots``, started afresh (ArduCopter --wipe) each boot."""

    def __init__(self, name: str, autopilot: str, instance: int, root: Path) -> None:
        super().__init__(name, autopilot, instance + 1,
                         traffic=ADSB_AIRCRAFT if autopilot == ARDUPILOT else 0)
        self.instance = instance
        self.root = root
        self.bins = SitlBinaries.from_env()
        self.boots = 0

    def start(self) -> tuple[Link, Link]:
        self.boots += 1
        workdir = self.root / f"{self.name}-{self.boots}"
        if workdir.exists():
            shutil.rmtree(workdir)
        if self.autopilot == ARDUPILOT:
            ap = ArduCopter(self.bins, self.instance, workdir, home=AP_HOME, params=ADSB_PARAMS,
                            extra_args=("--serial5=sim:adsb",))
            self.proc = ap.__enter__()
            _real_time_priority(ap.proc)
            l1 = Link(f"tcp:127.0.0.1:{ap.serial0}", self.sysid, 245, "SERIAL0").open()
            l2 = Link(f"tcp:127.0.0.1:{ap.serial1}", self.sysid, 246, "SERIAL1").open()
            return l1, l2
        px4 = Px4(self.bins, self.instance, workdir)
        self.proc = px4.__enter__()
        _real_time_priority(px4.proc)
        l1 = Link(f"udpin:0.0.0.0:{PX4_ONBOARD_OUT_BASE + self.instance}", self.sysid, 245,
                  "onboard").open()
        l2 = Link(f"udpout:127.0.0.1:{px4.gcs_port}", self.sysid, 246, "gcs").open()
        return l1, l2

    def after_start(self) -> None:
        if self.autopilot == ARDUPILOT:
            self.l1.send(lambda mav: mav.param_set_send(self.sysid, 1, b"SIM_ADSB_COUNT",
                                                        float(self.traffic), 9))


def _target(autopilot: str) -> Iterator[SitlTarget]:
    root = out_root() / "probes"
    root.mkdir(parents=True, exist_ok=True)
    name = "arducopter" if autopilot == ARDUPILOT else "px4"
    t = SitlTarget(name, autopilot, AP_INSTANCE if autopilot == ARDUPILOT else PX4_INSTANCE, root)
    t.boot()
    try:
        yield t
    finally:
        t.stop()
        with (out_root() / "probes.jsonl").open("a", encoding="utf-8") as f:
            for probe, m in t.measured.items():
                f.write(json.dumps({"target": name, "probe": probe, "t": round(time.time(), 1), **m},
                                   default=str) + "\n")


@pytest.fixture(scope="module")
def arducopter() -> Iterator[SitlTarget]:
    """One real ArduCopter (with simulated ADS-B traffic), shared by its probes."""
    yield from _target(ARDUPILOT)


@pytest.fixture(scope="module")
def px4() -> Iterator[SitlTarget]:
    """One real PX4 SIH, shared by its probes."""
    yield from _target(PX4)


@pytest.mark.parametrize("probe", probe_names(ARDUPILOT))
def test_arducopter(arducopter: SitlTarget, probe: str) -> None:
    PROBES[probe](arducopter)


@pytest.mark.parametrize("probe", probe_names(PX4))
def test_px4(px4: SitlTarget, probe: str) -> None:
    PROBES[probe](px4)
