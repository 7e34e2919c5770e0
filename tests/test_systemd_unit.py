"""systemd/companion.service passes `systemd-analyze verify` and has exposure <= 2.0."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

UNIT = Path(__file__).resolve().parents[1] / "systemd" / "companion.service"


def analyze() -> str:
    exe = shutil.which("systemd-analyze")
    assert exe, "systemd-analyze missing: scripts/test installs the systemd package"
    return exe


def unit_with_real_binary(tmp_path: Path) -> Path:
    """The unit with /usr/bin/companion pointing at this checkout's console script."""
    companion = Path(sys.executable).with_name("companion")
    text = UNIT.read_text().replace("/usr/bin/companion", str(companion))
    out = tmp_path / "companion.service"
    out.write_text(text)
    return out


def test_unit_verifies(tmp_path: Path) -> None:
    r = subprocess.run([analyze(), "verify", str(unit_with_real_binary(tmp_path))],
                       capture_output=True, text=True, timeout=60, check=False)
    problems = [ln for ln in (r.stdout + r.stderr).splitlines()
                if "companion.service" in ln]
    assert r.returncode == 0 and not problems, r.stdout + r.stderr


def test_unit_exposure_at_most_2(tmp_path: Path) -> None:
    r = subprocess.run([analyze(), "security", "--offline=true",
                        str(unit_with_real_binary(tmp_path))],
                       capture_output=True, text=True, timeout=60, check=False)
    m = re.search(r"Overall exposure level for companion.service: ([0-9.]+)", r.stdout)
    assert m, r.stdout + r.stderr
    assert float(m.group(1)) <= 2.0


def test_unit_contract() -> None:
    text = UNIT.read_text()
    for line in ("Type=notify", "ExecReload=/bin/kill -HUP $MAINPID", "Restart=on-failure",
                 "RestartPreventExitStatus=78", "NoNewPrivileges=yes", "ProtectSystem=strict",
                 "ProtectHome=yes", "PrivateTmp=yes", "SupplementaryGroups=dialout",
                 "RestrictAddressFamilies=AF_UNIX AF_INET AF_INET6", "CapabilityBoundingSet=",
                 "SystemCallFilter=@system-service", "StateDirectory=companion",
                 "LogsDirectory=companion", "RuntimeDirectory=companion",
                 "RuntimeDirectoryMode=0700"):
        assert line in text.splitlines(), line
    assert re.search(r"^WatchdogSec=\d+", text, re.M)
