"""Real ArduCopter and PX4 SITL processes for the real-autopilot tier (``scripts/test-sitl``).

Each instance runs in its own working directory (eeprom, dataflash or ulog files, stdout),
in its own process group, and is stopped by that group. Ports and instance numbering follow
the autopilots' own conventions (docs in the SITL directory's README):

- ArduCopter instance I: SERIAL0 TCP 5760 + 10 I (the daemon's link), SERIAL1 5762 + 10 I
  (the monitor). Nothing runs until a client connects to SERIAL0.
- PX4 instance I (SIH): system id I + 1; onboard link sends to UDP 14540 + I, listens on
  14580 + I; GCS link listens on 18570 + I (the monitor).
"""

from __future__ import annotations

import contextlib
import math
import os
import signal
import socket
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType

ENV_SITL_DIR = "COMPANION_SITL_DIR"  # set by scripts/test-sitl: the unpacked archive
AP_SERIAL0_BASE = 5760
AP_SERIAL1_BASE = 5762
AP_PORT_STEP = 10
PX4_ONBOARD_OUT_BASE = 14540
PX4_ONBOARD_IN_BASE = 14580
PX4_GCS_BASE = 18570
START_TIMEOUT_S = 30.0  # the process listens / starts its simulator within this
STOP_TIMEOUT_S = 10.0
PORT_FREE_TIMEOUT_S = 20.0  # a stopping autopilot releases its ports within this
# ArduPilot's SITL home of its autotests (Canberra model airfield) and PX4's (Zurich).
AP_HOME = (-35.363261, 149.165230, 584.0)
PX4_HOME = (47.397742, 8.545594, 488.0)


class SitlMissing(RuntimeError):
    """The SITL binaries are not where the tier was told to find them."""


@dataclass(frozen=True)
class SitlBinaries:
    """Where the unpacked autopilots are."""

    ap_bin: Path
    ap_defaults: Path
    px4_dir: Path

    @classmethod
    def from_env(cls) -> SitlBinaries:
        """From $COMPANION_SITL_DIR (scripts/test-sitl sets it); SitlMissing if absent."""
        root = os.environ.get(ENV_SITL_DIR, "")
        if not root:
            raise SitlMissing(f"${ENV_SITL_DIR} is not set: run this tier with scripts/test-sitl")
        base = Path(root)
        bins = cls(base / "ardupilot" / "arducopter", base / "ardupilot" / "copter.parm", base / "px4")
        for p in (bins.ap_bin, bins.ap_defaults, bins.px4_dir / "bin" / "px4"):
            if not p.exists():
                raise SitlMissing(f"{p} not found (is {root} an unpacked SITL archive?)")
        return bins


def offset_home(home: tuple[float, float, float], east_m: float,
                north_m: float) -> tuple[float, float, float]:
    """A home ``east_m``/``north_m`` from ``home`` (flat-earth: metres over a few hundred)."""
    lat, lon, alt = home
    dlat = north_m / 111_320.0
    dlon = east_m / (111_320.0 * math.cos(math.radians(lat)))
    return (lat + dlat, lon + dlon, alt)


def _port_free_tcp(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("0.0.0.0", port))
        except OSError:
            return False
    return True


def _wait_port_free(port: int, timeout_s: float) -> bool:
    """True once nothing listens on tcp ``port`` (a previous flight's autopilot closing)."""
    deadline = time.monotonic() + timeout_s
    while not _port_free_tcp(port):
        if time.monotonic() > deadline:
            return False
        time.sleep(0.1)
    return True


class _Process:
    """One autopilot process in its own group, its stdout in ``workdir/stdout.log``."""

    def __init__(self, workdir: Path) -> None:
        self.workdir = workdir
        self.proc: subprocess.Popen[bytes] | None = None

    def _spawn(self, argv: list[str], env: dict[str, str] | None = None) -> None:
        self.workdir.mkdir(parents=True, exist_ok=True)
        out = (self.workdir / "stdout.log").open("wb")
        # SITL exits when its parent does: a shell that waits keeps it alive, in its own
        # session so that the whole group stops together.
        self.proc = subprocess.Popen(["bash", "-c", '"$@" & wait $!', "_", *argv], cwd=self.workdir,
                                     stdout=out, stderr=subprocess.STDOUT, start_new_session=True,
                                     env=env)
        out.close()

    def stop(self) -> None:
        """SIGTERM to the group, then SIGKILL after STOP_TIMEOUT_S; back once all of it is gone."""
        if self.proc is None:
            return
        group = self.proc.pid
        if self.proc.poll() is None:
            try:
                os.killpg(group, signal.SIGTERM)
                self.proc.wait(timeout=STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                os.killpg(group, signal.SIGKILL)
                self.proc.wait()
            except ProcessLookupError:
                pass
        # The shell exits at once; the autopilot under it may still be shutting down. The next
        # flight's instance of the same number must not start beside it: a PX4 started 4 ms
        # after the last one printed "Exiting NOW" lost its simulated baro and compass after
        # take-off, failed safe to a landing and never armed again.
        deadline = time.monotonic() + STOP_TIMEOUT_S
        while _group_alive(group):
            if time.monotonic() > deadline:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(group, signal.SIGKILL)
                break
            time.sleep(0.05)

    def stdout_text(self) -> str:
        """What the autopilot printed so far."""
        p = self.workdir / "stdout.log"
        return p.read_text(errors="replace") if p.exists() else ""


class ArduCopter(_Process):
    """``with ArduCopter(bins, I, workdir, home=..., params=...)``: a real ArduCopter SITL."""

    autopilot = "ardupilot"

    def __init__(self, bins: SitlBinaries, instance: int, workdir: Path, *,
                 home: tuple[float, float, float] = AP_HOME, params: dict[str, float] | None = None,
                 extra_args: tuple[str, ...] = ()) -> None:
        super().__init__(workdir)
        self.bins = bins
        self.instance = instance
        self.home = home
        self.params = dict(params or {})
        self.extra_args = extra_args

    @property
    def sysid(self) -> int:
        """The system id we give it (instance + 1)."""
        return self.instance + 1

    @property
    def serial0(self) -> int:
        """SERIAL0's TCP port: the daemon's link."""
        return AP_SERIAL0_BASE + AP_PORT_STEP * self.instance

    @property
    def serial1(self) -> int:
        """SERIAL1's TCP port: the monitor's link."""
        return AP_SERIAL1_BASE + AP_PORT_STEP * self.instance

    @property
    def daemon_link(self) -> str:
        """The connection string of the daemon's link."""
        return f"tcp:127.0.0.1:{self.serial0}"

    def __enter__(self) -> ArduCopter:
        # The shell that waits exits at once; the previous flight's autopilot under it may
        # still be closing the same ports.
        if not _wait_port_free(self.serial0, PORT_FREE_TIMEOUT_S):
            raise RuntimeError(f"tcp {self.serial0} is in use: another ArduCopter instance {self.instance}?")
        defaults = str(self.bins.ap_defaults)
        if self.params:
            extra = self.workdir / "extra.parm"
            self.workdir.mkdir(parents=True, exist_ok=True)
            extra.write_text("".join(f"{k} {v:g}\n" for k, v in self.params.items()), encoding="utf-8")
            defaults += f",{extra}"
        lat, lon, alt = self.home
        self._spawn([str(self.bins.ap_bin), "--model", "+", "--speedup", "1", "--defaults", defaults,
                     f"-I{self.instance}", "--sysid", str(self.sysid),
                     f"--home={lat:.7f},{lon:.7f},{alt:.1f},0", "--wipe", *self.extra_args])
        assert self.proc is not None
        _wait_tcp_listen(self.serial0, START_TIMEOUT_S, self.proc)
        return self

    def __exit__(self, et: type[BaseException] | None, e: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.stop()


def _group_alive(group: int) -> bool:
    """True while a process of process group ``group`` runs (zombies, waiting to be reaped
    by init, do not count)."""
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            text = stat.read_text()
        except OSError:  # it exited while we looked
            continue
        # pid (comm) state ppid pgrp ...: comm may hold spaces and parentheses.
        fields = text[text.rfind(")") + 2:].split()
        if len(fields) > 2 and int(fields[2]) == group and fields[0] != "Z":
            return True
    return False


def _wait_tcp_listen(port: int, timeout_s: float, proc: subprocess.Popen[bytes]) -> None:
    """Wait until something listens on ``port`` without connecting (a connect starts SITL)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"SITL exited early (rc {proc.returncode})")
        if not _port_free_tcp(port):
            return
        time.sleep(0.1)
    raise RuntimeError(f"SITL not listening on tcp {port} after {timeout_s} s")


class Px4(_Process):
    """``with Px4(bins, I, workdir, home=...)``: a real PX4 SITL (SIH quadrotor)."""

    autopilot = "px4"

    def __init__(self, bins: SitlBinaries, instance: int, workdir: Path, *,
                 home: tuple[float, float, float] = PX4_HOME) -> None:
        super().__init__(workdir)
        self.bins = bins
        self.instance = instance
        self.home = home

    @property
    def sysid(self) -> int:
        """PX4's system id for this instance."""
        return self.instance + 1

    @property
    def daemon_link(self) -> str:
        """The daemon binds the port PX4's onboard link sends to."""
        return f"udpin:0.0.0.0:{PX4_ONBOARD_OUT_BASE + self.instance}"

    @property
    def gcs_port(self) -> int:
        """PX4's GCS link listens here: the monitor."""
        return PX4_GCS_BASE + self.instance

    def __enter__(self) -> Px4:
        self.workdir.mkdir(parents=True, exist_ok=True)
        etc = self.workdir / "etc"
        if not etc.exists():
            etc.symlink_to(self.bins.px4_dir / "etc")
        lat, lon, alt = self.home
        env = dict(os.environ, PX4_SIMULATOR="sihsim", PX4_SIM_MODEL="sihsim_quadx",
                   PX4_HOME_LAT=f"{lat:.7f}", PX4_HOME_LON=f"{lon:.7f}", PX4_HOME_ALT=f"{alt:.1f}")
        self._spawn([str(self.bins.px4_dir / "bin" / "px4"), "-i", str(self.instance), "-d"], env=env)
        deadline = time.monotonic() + START_TIMEOUT_S
        assert self.proc is not None
        while "Startup script returned successfully" not in self.stdout_text():
            if self.proc.poll() is not None:
                raise RuntimeError(f"PX4 exited early (rc {self.proc.returncode}): "
                                   f"{self.stdout_text()[-500:]}")
            if time.monotonic() > deadline:
                raise RuntimeError(f"PX4 instance {self.instance} did not start in {START_TIMEOUT_S} s")
            time.sleep(0.2)
        return self

    def __exit__(self, et: type[BaseException] | None, e: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.stop()


Autopilot = ArduCopter | Px4
